"""The policy: on-board tokens, goal-pose token, language token, CCTV tokens, 4H action tokens (paper §III-B).

Pure torch; it knows no simulator. Attention is built from ``nn.Linear`` layers rather than
``nn.MultiheadAttention``, whose fused eval-mode fast path bypasses LoRA adapters (see
shared/notes/attribution-and-lora.md); a test checks that an adapter changes eval-mode outputs.

Vision cells pass through the alignment head of the miniature SigLIP into the language encoder's
space, and one token projector maps both that space and the instruction embedding into the
backbone, so a named object's cells and its name start out as neighbouring tokens.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from infravla import floorplan
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.vision import (
    SHIPPED_VISION_PATCH,
    AlignmentHead,
    PatchEncoder,
    VisionConfig,
    images_to_tensor,
    load_vision_state,
)


class Attention(nn.Module):
    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))

    def forward(
        self,
        x: torch.Tensor,
        queries: slice | None = None,
        mask: torch.Tensor | None = None,
        context: tuple[torch.Tensor, torch.Tensor] | None = None,
        readers: slice | None = None,
    ) -> torch.Tensor:
        """Self-attention over ``x``; with ``queries``, only those tokens' outputs (keys and values still
        come from every token). ``mask``: (n, n) boolean, True where a token may attend (None: all).
        ``context``: (keys, values) (B, m, d) of tokens that are attended to but have no outputs, or
        (B, heads, n + m, d / heads) buffers holding them after n free rows, which this fills with x's own
        keys and values (``CCTVTokenCache.context_kv``): the same attention without concatenating the
        context every step. ``readers``: the slice of x's tokens that attend to the context (None: all); a
        ``queries`` slice must lie within it."""
        b, n, d = x.shape
        h = self.heads
        xq = x if queries is None else x[:, queries]
        q = self.q(xq).view(b, xq.shape[1], h, d // h).transpose(1, 2)
        k, v = self.k(x), self.v(x)
        if mask is not None and queries is not None:
            mask = mask[queries]
        if context is not None and context[0].dim() == 4:
            k_all, v_all = context
            k_all[:, :, :n] = k.view(b, n, h, d // h).transpose(1, 2)
            v_all[:, :, :n] = v.view(b, n, h, d // h).transpose(1, 2)
        else:
            if context is not None:
                k, v = torch.cat([k, context[0]], 1), torch.cat([v, context[1]], 1)
            k_all, v_all = (t.view(b, t.shape[1], h, d // h).transpose(1, 2) for t in (k, v))
        if context is None or readers is None or queries is not None:
            y = F.scaled_dot_product_attention(q, k_all, v_all, attn_mask=mask)
        else:  # only the readers see the context, the others x alone (mask is None with a context)
            r0, r1 = readers.start, readers.stop
            own = F.scaled_dot_product_attention(q, k_all[:, :, :n], v_all[:, :, :n])
            read = F.scaled_dot_product_attention(q[:, :, r0:r1], k_all, v_all)
            y = torch.cat([own[:, :, :r0], read, own[:, :, r1:]], 2)
        return self.o(y.transpose(1, 2).reshape(b, xq.shape[1], d))


class Block(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = Attention(d, heads)
        hidden = int(d * mlp_ratio)
        self.fc1, self.fc2 = nn.Linear(d, hidden), nn.Linear(hidden, d)

    def context_kv(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Keys and values this block reads from read-only tokens (B, m, d): per token, through its own norm."""
        c = self.ln1(context)
        return self.attn.k(c), self.attn.v(c)

    def forward(
        self,
        x: torch.Tensor,
        queries: slice | None = None,
        mask: torch.Tensor | None = None,
        context: tuple[torch.Tensor, torch.Tensor] | None = None,
        readers: slice | None = None,
    ) -> torch.Tensor:
        """``context``: this block's (keys, values) of read-only tokens (``context_kv``), attended to by
        ``x`` (only its ``readers`` slice of tokens, if given) but not updated, so every block reads the same tokens."""
        h = self.attn(self.ln1(x), queries, mask, context, readers)
        x = (x if queries is None else x[:, queries]) + h
        return x + self.fc2(F.gelu(self.fc1(self.ln2(x))))


def similarity_init(attn, gain: float) -> None:
    """Make the first attention layer's scores a (scaled) inner product of the tokens themselves.

    With W_k = W_q = G (random Gaussian, scaled), q . k = x^T G^T G y ~ gain^2 x . y: a random
    projection preserves inner products (Johnson-Lindenstrauss), so from the first step the
    instruction token attends to the CCTV tokens most similar to it, which the aligned encoder has
    made the tokens of the named object. Only an initialisation: training may change it freely.
    """
    with torch.no_grad():
        d = attn.q.weight.shape[0]
        g = torch.randn(d, d) * gain / d**0.5
        attn.q.weight.copy_(g)
        attn.k.weight.copy_(g)
        attn.q.bias.zero_()
        attn.k.bias.zero_()


class ImageTokenizer(nn.Module):
    """Patch encoder -> (pooled) cells -> alignment head -> token projector (shared with language)."""

    def __init__(self, cfg: InfraVLAConfig, vision: VisionConfig | None = None):
        super().__init__()
        vision = vision or cfg.vision
        self.encoder = PatchEncoder(vision)
        self.align = AlignmentHead(vision)

    def stem(self, images: torch.Tensor, pool: int) -> torch.Tensor:
        """uint8 (N, H, W, 3) images (or float (N, 3, H, W) in [-1, 1]) -> pooled cell features (N, cells, width)."""
        f = self.encoder(images_to_tensor(images) if images.dtype == torch.uint8 else images)
        if pool > 1:
            f = F.avg_pool2d(f, pool)
        return f.flatten(2).transpose(1, 2)

    def features(self, x: torch.Tensor, pool: int) -> torch.Tensor:
        """Images, or stem features precomputed by ``stem`` (3-D float), -> pooled stem features.

        Accepting precomputed features lets training with a frozen stem encode each frame once.
        """
        return x.float() if x.dim() == 3 and x.dtype != torch.uint8 else self.stem(x, pool)

    def cells(self, x: torch.Tensor, pool: int) -> torch.Tensor:
        """Images or precomputed stem features -> (N, cells, text_dim), unnormalised."""
        return self.align.proj(self.features(x, pool))


CAMERA_FEATURES = 7


def camera_features(cameras) -> torch.Tensor:
    """(N, 7) what a CCTV token with camera_embedding "pose" knows of its camera: the mount point (x, y in
    units of 25 m, z of 8 m), the optical axis (unit vector) and tan(fov / 2). ``cameras``: objects with
    ``eye`` or ``position``, ``target`` and ``fov_deg`` (``floorplan.CameraPose``, ``protocol.CameraView``)."""
    rows = []
    for c in cameras:
        eye = np.asarray(getattr(c, "eye", None) or c.position, np.float64)
        axis = np.asarray(c.target, np.float64) - eye
        axis /= np.linalg.norm(axis)
        rows.append([eye[0] / 25, eye[1] / 25, eye[2] / 8, *axis, np.tan(np.radians(c.fov_deg) / 2)])
    return torch.tensor(rows, dtype=torch.float32).reshape(-1, CAMERA_FEATURES)


class InfraVLAPolicy(nn.Module):
    def __init__(self, cfg: InfraVLAConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or InfraVLAConfig()
        d = cfg.d_model
        self.onboard = ImageTokenizer(cfg)
        self.token_proj = nn.Sequential(nn.LayerNorm(cfg.text_dim), nn.Linear(cfg.text_dim, d))
        self.onboard_pos = nn.Parameter(torch.randn((cfg.onboard_size // 8) ** 2, d) * 0.02)
        self.goal_mlp = nn.Sequential(nn.Linear(5, d), nn.GELU(), nn.Linear(d, d))
        if cfg.robot_pose:
            self.add_robot_pose()
        self.type_emb = nn.Parameter(torch.randn(5, d) * 0.02)  # onboard, goal, language, cctv, action
        self.action_pos = nn.Parameter(torch.randn(cfg.n_action_tokens, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, cfg.n_heads, cfg.mlp_ratio) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, 1)
        if cfg.similarity_init:
            similarity_init(self.blocks[0].attn, cfg.similarity_gain)
        if cfg.use_cctv:
            self.add_cctv()
        self._vocabulary = None  # (instructions, (V, 384) embeddings), computed on first use

    # --- language ------------------------------------------------------------------------
    def ground(self, lang: torch.Tensor) -> torch.Tensor:
        """(B, 384) instruction embeddings -> the same, each replaced by the embedding of the nearest
        instruction of ``cfg.instruction_vocabulary`` (cosine) at inference; rows without an instruction
        (zeros) stay zero. In training mode, or without a vocabulary, ``lang`` is returned as it is."""
        voc = self.cfg.instruction_vocabulary
        if not voc or self.training:
            return lang
        if self._vocabulary is None or self._vocabulary[0] != voc:
            from infravla.policy import language

            self._vocabulary = (voc, torch.from_numpy(language.embed(list(voc))))
        v = self._vocabulary[1].to(lang)
        nearest = v[(lang @ v.T).argmax(1)]
        return torch.where(lang.norm(dim=-1, keepdim=True) > 0, nearest, lang)

    # --- InfraVLA's extension ---------------------------------------------------------------
    def add_robot_pose(self) -> None:
        """Let the goal token carry the robot's own pose (``goal[:, 5:9]``, see ``inputs.goal_features``).
        Its last layer starts at zero, so a checkpoint it is added to acts exactly as before until trained."""
        d = self.cfg.d_model
        self.cfg.robot_pose = True
        self.pose_mlp = nn.Sequential(nn.Linear(4, d), nn.GELU(), nn.Linear(d, d))
        with torch.no_grad():
            self.pose_mlp[2].weight.zero_()
            self.pose_mlp[2].bias.zero_()

    def add_cctv(self) -> None:
        """Add the CCTV branch, initialised from the on-board encoder and projector (paper §III-B)."""
        cfg, d = self.cfg, self.cfg.d_model
        cfg.use_cctv = True
        if cfg.cctv_stem == "patch":  # an encoder of its own, aligned by its own stage 0 (load_cctv_vision)
            self.cctv = ImageTokenizer(cfg, VisionConfig(**{**cfg.vision.to_dict(), "stem": "patch"}))
        else:
            self.cctv = None if cfg.shared_cctv_encoder else copy.deepcopy(self.onboard)
        self.cctv_token_proj = None if cfg.shared_cctv_encoder else copy.deepcopy(self.token_proj)
        n = (cfg.cctv_size // 8 // cfg.cctv_pool) ** 2
        self.cctv_pos = nn.Parameter(torch.randn(n, d) * 0.02)
        if cfg.camera_embedding == "pose":
            self.camera_mlp = nn.Sequential(nn.Linear(CAMERA_FEATURES, d), nn.GELU(), nn.Linear(d, d))
            with torch.no_grad():  # start as small as the index embedding does
                self.camera_mlp[2].weight.mul_(0.1)
                self.camera_mlp[2].bias.zero_()
            # the cameras of the views it is shown (the paper facility's until set_cameras says otherwise);
            # not saved with the weights: they are the facility's, not the policy's
            self.register_buffer("camera_feats", camera_features(floorplan.PAPER.cameras), persistent=False)
            self.cameras_version = 0
        else:
            self.view_emb = nn.Parameter(torch.randn(cfg.n_cctv, d) * 0.02)
        if cfg.cctv_relevance:
            # A frozen copy of the alignment head (build_policy loads the shipped one into it), so the
            # relevance stays the pretrained comparison while the policy's own head adapts.
            self.relevance_align = copy.deepcopy((self.onboard if self.cctv is None else self.cctv).align)
            self.relevance_align.requires_grad_(False)
            self.relevance_emb = nn.Parameter(torch.randn(d) * 0.1)

    def relevance(self, feats: torch.Tensor, lang: torch.Tensor) -> torch.Tensor:
        """(B, N, cells, width) pooled CCTV stem features and (B, 384) instructions -> (B, N * cells).

        Cosine of each cell's frozen aligned embedding to the instruction, standardised per sample over
        every CCTV token; zero for a sample without an instruction.
        """
        b = feats.shape[0]
        al = F.normalize(self.relevance_align.proj(feats.flatten(1, 2)), dim=-1)  # (B, N * cells, D)
        norm = lang.norm(dim=-1, keepdim=True)
        r = (al @ (lang / norm.clamp_min(1e-8))[:, :, None]).squeeze(-1)
        z = (r - r.mean(1, keepdim=True)) / (r.std(1, keepdim=True) + 1e-6)
        return z * (norm > 0).float().view(b, 1)

    def n_tokens(self) -> int:
        cfg = self.cfg
        n = (cfg.onboard_size // 8) ** 2 + 2 + cfg.n_action_tokens
        if cfg.use_cctv:
            n += cfg.n_cctv * (cfg.cctv_size // 8 // cfg.cctv_pool) ** 2
        return n

    # --- forward -------------------------------------------------------------------------
    def cctv_content(self, f: torch.Tensor) -> torch.Tensor:
        """Pooled CCTV stem features (..., cells, width) -> the tokens' content (..., cells, d), cell by cell."""
        tok = self.onboard if self.cctv is None else self.cctv
        proj = self.token_proj if self.cctv_token_proj is None else self.cctv_token_proj
        return proj(tok.align.proj(f))

    def set_cameras(self, cameras) -> None:
        """With camera_embedding "pose": the cameras of the ceiling views to come, in their order (see
        ``camera_features``). An "index" policy knows its views by position and ignores this."""
        if self.cfg.camera_embedding != "pose":
            return
        f = camera_features(cameras).to(self.camera_feats)
        if f.shape != self.camera_feats.shape or not torch.equal(f, self.camera_feats):
            self.camera_feats = f
            self.cameras_version += 1

    def view_terms(self, n: int) -> torch.Tensor:
        """(n, d): what tells the n views' tokens apart, by position ("index") or by camera ("pose")."""
        if self.cfg.camera_embedding == "pose":
            if n != len(self.camera_feats):
                raise ValueError(
                    f"{n} ceiling views but {len(self.camera_feats)} cameras: set_cameras() with the views' cameras first"
                )
            return self.camera_mlp(self.camera_feats)
        if n > self.cfg.n_cctv:
            raise ValueError(
                f"this policy reads {self.cfg.n_cctv} ceiling views by their position; got {n} "
                '(a policy with camera_embedding "pose" takes any number)'
            )
        return self.view_emb[:n]

    def cctv_position(self, content: torch.Tensor, n: int) -> torch.Tensor:
        """CCTV token content (..., n, cells, d) plus what each token adds for its cell and view (position,
        view, type), added in this order so that a cached token rounds as the full computation does."""
        return content + self.cctv_pos + self.view_terms(n)[:, None] + self.type_emb[3]

    def token_parts(self, onboard, goal, lang, cctv=None, cache=None) -> dict:
        """Each modality's tokens (B, n_k, d), in sequence order (arguments as ``embed_tokens``)."""
        cfg = self.cfg
        b = onboard.shape[0]
        lang = self.ground(lang)
        instr = lang
        if not cfg.instruction_in_backbone:
            if not (cfg.use_cctv and cfg.cctv_relevance):
                raise ValueError(
                    "instruction_in_backbone=False needs use_cctv and cctv_relevance: without the "
                    "relevance channel the policy would get no instruction at all"
                )
            instr = torch.zeros_like(lang)
        ob = self.token_proj(self.onboard.cells(onboard, 1)) + self.onboard_pos + self.type_emb[0]
        g = self.goal_mlp(goal[:, :5])
        if cfg.robot_pose:
            if goal.shape[1] < 9:
                raise ValueError("this policy reads the robot's pose: pass goal=(B, 9) (inputs.goal_features)")
            g = g + self.pose_mlp(goal[:, 5:9])
        gt = g[:, None] + self.type_emb[1]
        lt = self.token_proj(instr)[:, None] + self.type_emb[2]
        parts = {"onboard": ob, "goal": gt, "language": lt}
        if cfg.use_cctv:
            if cctv is None:
                raise ValueError("this policy uses CCTV views: pass cctv=(B, N, H, W, 3)")
            tok = self.onboard if self.cctv is None else self.cctv
            n = cctv.shape[1]
            f = tok.features(cctv.flatten(0, 1), cfg.cctv_pool)
            if cache is not None:
                c = cache.tokens(f.view(b, n, *f.shape[1:]))
            else:
                c = self.cctv_position(self.cctv_content(f).view(b, n, -1, cfg.d_model), n)
                c = c.reshape(b, -1, cfg.d_model)
            if cfg.cctv_relevance:
                c = c + self.relevance(f.view(b, n, *f.shape[1:]), lang)[..., None] * self.relevance_emb
            parts["cctv"] = c
        act = (self.action_pos + self.type_emb[4]).expand(b, -1, -1)
        if cfg.instructed_action_tokens:
            act = act + self.token_proj(instr)[:, None]
        if cfg.use_cctv and cfg.cctv_relevance:
            act = act + self.relevance_emb  # the query for "the cells most like the instruction"
        order = (
            ["onboard", "goal", "language", "cctv"] if not cfg.cctv_first else ["cctv", "onboard", "goal", "language"]
        )
        order = [k for k in order if k in parts] + ["action"]
        parts["action"] = act
        return {k: parts[k] for k in order}

    def embed_tokens(self, onboard, goal, lang, cctv=None, cache=None) -> tuple[torch.Tensor, dict]:
        """Assemble the token sequence; returns it and the slice of each modality (for attribution).

        onboard (B, h, w, 3) uint8; goal (B, 5 or 9): goal pose in the robot frame (x, y, cos, sin) and a
        flag 1 when a pose goal is given; lang (B, 384) instruction embeddings (zeros when none);
        cctv (B, N, H, W, 3) uint8. Instead of images, onboard (B, cells, width) and cctv
        (B, N, cells, width) may be stem features from ``ImageTokenizer.stem`` (frozen-stem training).
        ``cache``: a ``CCTVTokenCache`` (closed loop, batch of one) that reuses the unchanged cells' tokens.
        """
        return _assemble(self.token_parts(onboard, goal, lang, cctv, cache))

    def load_aligned_vision(self, path) -> None:
        """Load the miniature SigLIP encoder and alignment head into the on-board tokenizer (and copy it to
        the CCTV branch, which is initialised from the on-board one)."""
        enc_state, align_state = load_vision_state(path)
        self.onboard.encoder.load_state_dict(enc_state)
        self.onboard.align.load_state_dict(align_state)
        if self.cfg.use_cctv and self.cctv is not None and self.cfg.cctv_stem == "conv":
            self.cctv.load_state_dict(self.onboard.state_dict())
        self.load_cctv_stage0(path)

    def load_cctv_stage0(self, path) -> None:
        """What the CCTV branch takes from a stage 0 once it exists: with ``cctv_stem`` "patch" its own
        (``load_cctv_vision``), else only the relevance head of ``path`` (its encoder is the on-board one's)."""
        if self.cfg.use_cctv and self.cfg.cctv_stem == "patch":
            self.load_cctv_vision()
        else:
            self.load_relevance_head(path)

    def load_cctv_vision(self, path=None) -> None:
        """Load a patch-stem stage 0 (default: the shipped ``vision-patch``) into the CCTV tokenizer of a
        policy with ``cctv_stem`` "patch", and its alignment head into the frozen relevance copy if any."""
        if self.cfg.cctv_stem != "patch" or self.cctv is None:
            raise ValueError('load_cctv_vision: this policy has no CCTV encoder of its own (cctv_stem "patch")')
        enc_state, align_state = load_vision_state(path or SHIPPED_VISION_PATCH)
        self.cctv.encoder.load_state_dict(enc_state)
        self.cctv.align.load_state_dict(align_state)
        if getattr(self, "relevance_align", None) is not None:
            self.relevance_align.load_state_dict(align_state)

    def load_relevance_head(self, path) -> None:
        """Put the miniature SigLIP's own alignment head into the frozen relevance copy (if there is one)."""
        if getattr(self, "relevance_align", None) is not None:
            self.relevance_align.load_state_dict(load_vision_state(path)[1])

    def freeze_stems(self) -> None:
        """Freeze the convolutional stems (Table VI-style switch ``freeze_vision_stem``): the language-aligned
        cell features stay as pretrained, so each dataset frame can be encoded once (see train/stems.py)."""
        for tok in (self.onboard, getattr(self, "cctv", None)):
            if tok is not None:
                tok.encoder.requires_grad_(False)

    def attention_mask(self, slices: dict, n: int, device=None) -> torch.Tensor | None:
        """None (every token attends to every token), or with ``causal`` the paper's decoder-style mask:
        each token attends to itself and the tokens before it, and the action tokens, decoded in
        parallel, to each other as well (as in OpenVLA-OFT, which OmniVLA builds on)."""
        if not self.cfg.causal:
            return None
        m = torch.ones(n, n, dtype=torch.bool, device=device).tril()
        a = slices["action"]
        m[a, a] = True
        return m

    def backbone(self, tokens: torch.Tensor, slices: dict, cache=None) -> torch.Tensor:
        """The blocks and the head over an ``embed_tokens`` sequence -> waypoints (B, H, 4)."""
        if self.cfg.cctv_read_only and "cctv" in slices:
            # The CCTV tokens leave the sequence and become every block's read-only keys and values.
            c = slices["cctv"]
            x = torch.cat([tokens[:, : c.start], tokens[:, c.stop :]], 1)
            slices = {k: _shift(s, c) for k, s in slices.items() if k != "cctv"}
            return self._blocks(x, slices, self._read_only_context(tokens[:, c], cache, x.shape[1]))
        return self._blocks(tokens, slices)

    def _read_only_context(self, cctv_tokens: torch.Tensor, cache=None, n_seq: int = 0) -> list:
        """Each block's (keys, values) of the read-only CCTV tokens; from ``cache``, as buffers with
        ``n_seq`` free rows first for the sequence's own (``Attention.forward``)."""
        if self.cfg.causal:
            raise ValueError(
                "cctv_read_only does not combine with causal: the CCTV tokens are no longer "
                "in the sequence the causal mask orders"
            )
        if cache is not None:
            return cache.context_kv(n_seq)
        k = self.reading_blocks()
        return [blk.context_kv(cctv_tokens) for blk in self.blocks[:k]] + [None] * (len(self.blocks) - k)

    def reading_blocks(self) -> int:
        """How many blocks, from the first, read the read-only CCTV tokens: all, except the last when its
        queries (the action tokens) are not among ``cctv_readers``."""
        return len(self.blocks) - (self.cfg.cctv_readers == "instruction")

    def _blocks(self, x: torch.Tensor, slices: dict, context: list | None = None) -> torch.Tensor:
        readers = None
        if context is not None and self.cfg.cctv_readers != "all":
            # the sequence is on-board, goal, language, action: the goal and language tokens read the
            # cameras, and with "query" the action tokens too
            end = slices["action"].stop if self.cfg.cctv_readers == "query" else slices["language"].stop
            readers = slice(slices["goal"].start, end)
        context = context or [None] * len(self.blocks)
        mask = self.attention_mask(slices, x.shape[1], x.device)
        for blk, ctx in zip(self.blocks[:-1], context[:-1]):
            x = blk(x, None, mask, ctx, readers)
        # Only the action tokens are read out, so the last block computes just their outputs: the same
        # result for a fraction of that block's cost (the CCTV tokens make up most of the sequence).
        x = self.blocks[-1](x, slices["action"], mask, context[-1], readers)
        a = self.head(self.ln_f(x)).squeeze(-1)  # (B, 4H)
        return a.view(-1, self.cfg.horizon, 4)

    def forward(self, onboard, goal, lang, cctv=None, cache=None) -> torch.Tensor:
        """Predicted waypoints (B, H, 4): x forward, y left, cos, sin of the yaw, in the robot frame.
        ``cache``: a ``CCTVTokenCache`` for closed-loop inference (the same result)."""
        parts = self.token_parts(onboard, goal, lang, cctv, cache)
        if self.cfg.cctv_read_only and "cctv" in parts:  # the sequence without them, built directly
            c = parts.pop("cctv")
            x, slices = _assemble(parts)
            return self._blocks(x, slices, self._read_only_context(c, cache, x.shape[1]))
        return self._blocks(*_assemble(parts))


class CCTVTokenCache:
    """The CCTV tokens of the last closed-loop step, recomputed only for the cells whose pooled stem
    features changed (in closed loop, only the robot moves in a ceiling view); with ``cctv_read_only``
    also every block's keys and values of them, which then depend on their own cell alone.

    Every step is still computed in full from its inputs: a cell's token depends only on that cell's
    features, view and position, so reusing an unchanged cell's token gives the same result (up to float
    rounding); a test checks it. Inference only (batch of one, no gradients, weights fixed while the cache
    lives). Not used with ``cctv_relevance``, whose standardisation over all cells ties each token to
    every other cell.
    """

    def __init__(self, model: InfraVLAPolicy):
        if model.cfg.cctv_relevance:
            raise ValueError(
                "CCTVTokenCache does not apply to cctv_relevance policies (each token depends on every cell)"
            )
        self.model = model
        self.feats: torch.Tensor | None = None  # (N * cells, width) of the last step
        self.tok: torch.Tensor | None = None  # (N * cells, d)
        # per block, (keys, values) buffers (1, heads, n_seq + N * cells, d / heads), views of one tensor
        self.kv: list | None = None
        self._kv_all: torch.Tensor | None = None
        self.recomputed_share = 1.0
        self._rows = torch.zeros(0, dtype=torch.long)
        self._fused = None
        self._expected: np.ndarray | None = None
        self._version = getattr(model, "cameras_version", 0)

    def expect(self, rows: np.ndarray) -> None:
        """Tell the next ``tokens`` call that only these cells (flat view * cells + cell) can have changed
        since the last one (the incremental stem knows which), so it skips comparing every cell."""
        self._expected = np.asarray(rows, dtype=np.int64)

    def _fuse(self) -> tuple[torch.Tensor, torch.Tensor, float] | None:
        """Every block's key and value projections of its normed input as one matrix: LN_b(c) = n(c) * g_b + h_b
        with n the plain standardisation, so K_b = n(c) (W_b * g_b)^T + (W_b h_b + bias_b), one product for
        all blocks that read them. None for adapted (unmerged LoRA) layers, which then run one by one."""
        blocks = self.model.blocks[: self.model.reading_blocks()]
        if not all(type(m) is nn.Linear for b in blocks for m in (b.attn.k, b.attn.v)):
            return None
        w, bias = [], []
        for b in blocks:
            for lin in (b.attn.k, b.attn.v):
                w.append(lin.weight * b.ln1.weight)
                bias.append(lin.weight @ b.ln1.bias + lin.bias)
        return torch.cat(w).t().contiguous(), torch.cat(bias), blocks[0].ln1.eps

    @torch.no_grad()
    def tokens(self, f: torch.Tensor) -> torch.Tensor:
        """(1, N, cells, width) pooled stem features -> (1, N * cells, d) CCTV tokens."""
        if f.shape[0] != 1:
            raise ValueError("CCTVTokenCache serves a batch of one")
        m = self.model
        expected, self._expected = self._expected, None
        n_cells = f.shape[1] * f.shape[2]
        version = getattr(m, "cameras_version", 0)  # other cameras: every token's view term changes
        if self.feats is None or self.feats.shape != (n_cells, f.shape[3]) or version != self._version:
            self._version = version
            flat = f.reshape(-1, f.shape[-1])
            rows = torch.arange(n_cells)
            self.feats = flat.clone()
            self.tok = torch.empty(n_cells, m.cfg.d_model)
            n, d = f.shape[1], m.cfg.d_model
            self._adds = (
                m.cctv_pos.expand(n, -1, -1).reshape(-1, d),
                m.view_terms(n)[:, None].expand(-1, f.shape[2], -1).reshape(-1, d),
                m.type_emb[3],
            )  # the full computation's additions, row by row
            self._kv_all = None
            new = flat
        elif expected is not None:  # only these can differ: gather them alone (f is often a strided view)
            rows = torch.from_numpy(expected)
            new = f[0, rows // f.shape[2], rows % f.shape[2]]
            self.feats[rows] = new
        else:  # numpy compares these few hundred rows several times faster than torch at this size
            flat = f.reshape(-1, f.shape[-1])
            rows = torch.from_numpy(np.flatnonzero((flat.numpy() != self.feats.numpy()).any(-1)))
            self.feats.copy_(flat)
            new = flat[rows]
        self.recomputed_share = len(rows) / n_cells
        self._rows = rows
        if len(rows):
            pos, view, typ = self._adds
            self.tok[rows] = m.cctv_content(new) + pos[rows] + view[rows] + typ
        return self.tok[None]

    @torch.no_grad()
    def context_kv(self, n_seq: int = 0) -> list:
        """Each block's (keys, values) of the tokens of the last ``tokens`` call, as (1, heads, n_seq + N *
        cells, d / heads) buffers whose first ``n_seq`` rows the block fills with the sequence's own keys
        and values (``Attention.forward``): only the changed cells' rows are written each step, and no
        block concatenates the context."""
        all_blocks, d = self.model.blocks, self.model.cfg.d_model
        blocks = all_blocks[: self.model.reading_blocks()]  # a block that reads no context needs none
        h = blocks[0].attn.heads
        m = len(self.tok)
        if self._kv_all is None or self._kv_all.shape[3] != n_seq + m:
            self._fused = self._fuse()
            rows = torch.arange(m)
            # One tensor for every block's keys and values, so a step writes the changed rows in one go.
            self._kv_all = torch.empty(2 * len(blocks), 1, h, n_seq + m, d // h)
            self.kv = [(self._kv_all[2 * i], self._kv_all[2 * i + 1]) for i in range(len(blocks))]
            self.kv += [None] * (len(all_blocks) - len(blocks))
        else:
            rows = self._rows
        if len(rows):
            x = self.tok[rows]
            if self._fused is not None:
                w, bias, eps = self._fused
                new = torch.addmm(bias, F.layer_norm(x, (d,), eps=eps), w)
            else:
                new = torch.cat([t for b in blocks for t in b.context_kv(x)], -1)
            # (rows, 2 * blocks * d) -> (2 * blocks, heads, rows, d / heads), into the rows after n_seq
            self._kv_all[:, 0, :, n_seq + rows] = new.view(len(rows), 2 * len(blocks), h, d // h).permute(1, 2, 0, 3)
        return self.kv


def _assemble(parts: dict) -> tuple[torch.Tensor, dict]:
    """The sequence of ``token_parts`` and each modality's slice of it."""
    slices, start = {}, 0
    for k, t in parts.items():
        slices[k] = slice(start, start + t.shape[1])
        start += t.shape[1]
    return torch.cat(list(parts.values()), 1), slices


def _shift(s: slice, removed: slice) -> slice:
    """``s`` in a sequence from which the (disjoint) slice ``removed`` was cut out."""
    n = removed.stop - removed.start
    return s if s.stop <= removed.start else slice(s.start - n, s.stop - n)


def waypoint_loss(pred: torch.Tensor, target: torch.Tensor, smooth_weight: float = 0.1) -> torch.Tensor:
    """Paper eq. (1): mean squared waypoint error + lambda x smoothness of consecutive predictions."""
    mse = ((pred - target) ** 2).sum(-1).mean(-1)
    smooth = ((pred[:, 1:] - pred[:, :-1]) ** 2).sum(-1).mean(-1)
    return (mse + smooth_weight * smooth).mean()


def lora_targets(model: InfraVLAPolicy) -> list[str]:
    """Every Linear (and the encoders' convolutions, our encoders' stand-in for ViT linears) that LoRA adapts,
    honouring the freeze switches of Table VI."""
    cfg = model.cfg
    out = []
    for name, m in model.named_modules():
        if not isinstance(m, (nn.Linear, nn.Conv2d)) or name == "head" or name.startswith("relevance_align"):
            continue
        if ".encoder." in name and cfg.freeze_vision_stem:
            continue
        if name.startswith("onboard.") and (cfg.freeze_onboard_encoder or cfg.freeze_encoder_and_backbone):
            continue
        if name.startswith(("blocks.", "ln_f")) and cfg.freeze_encoder_and_backbone:
            continue
        out.append(name)
    return out


def new_trainable_modules(model: InfraVLAPolicy) -> list[str]:
    """Parameters trained in full during fine-tuning: the regression head and what InfraVLA adds."""
    return ["head"]


def wrap_lora(model: InfraVLAPolicy):
    """Wrap with peft LoRA (rank 16, alpha 8 by default); the base weights freeze, adapters train."""
    from peft import LoraConfig, get_peft_model

    cfg = model.cfg
    lcfg = LoraConfig(
        r=cfg.lora_rank,
        lora_alpha=cfg.lora_alpha,
        lora_dropout=cfg.lora_dropout,
        target_modules=lora_targets(model),
        modules_to_save=new_trainable_modules(model),
    )
    peft_model = get_peft_model(model, lcfg)
    # The CCTV branch's position and view embeddings are new: train them in full.
    for name, p in peft_model.named_parameters():
        if any(k in name for k in ("cctv_pos", "view_emb", "camera_mlp", "pose_mlp", "relevance_emb")):
            p.requires_grad_(True)
    return peft_model


__all__ = ["InfraVLAConfig", "InfraVLAPolicy", "CCTVTokenCache", "waypoint_loss", "wrap_lora", "lora_targets"]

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

import torch
from torch import nn
from torch.nn import functional as F

from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.vision import AlignmentHead, PatchEncoder, images_to_tensor, load_vision_state


class Attention(nn.Module):
    def __init__(self, d: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))

    def forward(self, x: torch.Tensor, queries: slice | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Self-attention over ``x``; with ``queries``, only those tokens' outputs (keys and values still
        come from every token). ``mask``: (n, n) boolean, True where a token may attend (None: all)."""
        b, n, d = x.shape
        h = self.heads
        xq = x if queries is None else x[:, queries]
        q = self.q(xq).view(b, xq.shape[1], h, d // h).transpose(1, 2)
        k, v = (m(x).view(b, n, h, d // h).transpose(1, 2) for m in (self.k, self.v))
        if mask is not None and queries is not None:
            mask = mask[queries]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.o(y.transpose(1, 2).reshape(b, xq.shape[1], d))


class Block(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = Attention(d, heads)
        hidden = int(d * mlp_ratio)
        self.fc1, self.fc2 = nn.Linear(d, hidden), nn.Linear(hidden, d)

    def forward(self, x: torch.Tensor, queries: slice | None = None, mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.attn(self.ln1(x), queries, mask)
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

    def __init__(self, cfg: InfraVLAConfig):
        super().__init__()
        self.encoder = PatchEncoder(cfg.vision)
        self.align = AlignmentHead(cfg.vision)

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


class InfraVLAPolicy(nn.Module):
    def __init__(self, cfg: InfraVLAConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or InfraVLAConfig()
        d = cfg.d_model
        self.onboard = ImageTokenizer(cfg)
        self.token_proj = nn.Sequential(nn.LayerNorm(cfg.text_dim), nn.Linear(cfg.text_dim, d))
        self.onboard_pos = nn.Parameter(torch.randn((cfg.onboard_size // 8) ** 2, d) * 0.02)
        self.goal_mlp = nn.Sequential(nn.Linear(5, d), nn.GELU(), nn.Linear(d, d))
        self.type_emb = nn.Parameter(torch.randn(5, d) * 0.02)  # onboard, goal, language, cctv, action
        self.action_pos = nn.Parameter(torch.randn(cfg.n_action_tokens, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, cfg.n_heads, cfg.mlp_ratio) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, 1)
        if cfg.similarity_init:
            similarity_init(self.blocks[0].attn, cfg.similarity_gain)
        if cfg.use_cctv:
            self.add_cctv()

    # --- InfraVLA's extension ---------------------------------------------------------------
    def add_cctv(self) -> None:
        """Add the CCTV branch, initialised from the on-board encoder and projector (paper §III-B)."""
        cfg, d = self.cfg, self.cfg.d_model
        cfg.use_cctv = True
        self.cctv = None if cfg.shared_cctv_encoder else copy.deepcopy(self.onboard)
        self.cctv_token_proj = None if cfg.shared_cctv_encoder else copy.deepcopy(self.token_proj)
        n = (cfg.cctv_size // 8 // cfg.cctv_pool) ** 2
        self.cctv_pos = nn.Parameter(torch.randn(n, d) * 0.02)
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
    def embed_tokens(self, onboard, goal, lang, cctv=None) -> tuple[torch.Tensor, dict]:
        """Assemble the token sequence; returns it and the slice of each modality (for attribution).

        onboard (B, h, w, 3) uint8; goal (B, 5): goal pose in the robot frame (x, y, cos, sin) and a
        flag 1 when a pose goal is given; lang (B, 384) instruction embeddings (zeros when none);
        cctv (B, N, H, W, 3) uint8. Instead of images, onboard (B, cells, width) and cctv
        (B, N, cells, width) may be stem features from ``ImageTokenizer.stem`` (frozen-stem training).
        """
        cfg = self.cfg
        b = onboard.shape[0]
        instr = lang
        if not cfg.instruction_in_backbone:
            if not (cfg.use_cctv and cfg.cctv_relevance):
                raise ValueError("instruction_in_backbone=False needs use_cctv and cctv_relevance: without the "
                                 "relevance channel the policy would get no instruction at all")
            instr = torch.zeros_like(lang)
        ob = self.token_proj(self.onboard.cells(onboard, 1)) + self.onboard_pos + self.type_emb[0]
        gt = self.goal_mlp(goal)[:, None] + self.type_emb[1]
        lt = self.token_proj(instr)[:, None] + self.type_emb[2]
        parts = {"onboard": ob, "goal": gt, "language": lt}
        if cfg.use_cctv:
            if cctv is None:
                raise ValueError("this policy uses CCTV views: pass cctv=(B, N, H, W, 3)")
            tok = self.onboard if self.cctv is None else self.cctv
            proj = self.token_proj if self.cctv_token_proj is None else self.cctv_token_proj
            n = cctv.shape[1]
            f = tok.features(cctv.flatten(0, 1), cfg.cctv_pool)
            c = proj(tok.cells(f, cfg.cctv_pool))
            c = c.view(b, n, -1, cfg.d_model) + self.cctv_pos + self.view_emb[:n, None] + self.type_emb[3]
            c = c.reshape(b, -1, cfg.d_model)
            if cfg.cctv_relevance:
                c = c + self.relevance(f.view(b, n, *f.shape[1:]), lang)[..., None] * self.relevance_emb
            parts["cctv"] = c
        act = (self.action_pos + self.type_emb[4]).expand(b, -1, -1)
        if cfg.instructed_action_tokens:
            act = act + self.token_proj(instr)[:, None]
        if cfg.use_cctv and cfg.cctv_relevance:
            act = act + self.relevance_emb  # the query for "the cells most like the instruction"
        order = ["onboard", "goal", "language", "cctv"] if not cfg.cctv_first else ["cctv", "onboard", "goal", "language"]
        order = [k for k in order if k in parts] + ["action"]
        parts["action"] = act
        slices, start, seq = {}, 0, []
        for k in order:
            slices[k] = slice(start, start + parts[k].shape[1])
            start += parts[k].shape[1]
            seq.append(parts[k])
        return torch.cat(seq, 1), slices

    def load_aligned_vision(self, path) -> None:
        """Load the miniature SigLIP encoder and alignment head into the on-board tokenizer (and copy it to
        the CCTV branch, which is initialised from the on-board one)."""
        enc_state, align_state = load_vision_state(path)
        self.onboard.encoder.load_state_dict(enc_state)
        self.onboard.align.load_state_dict(align_state)
        if self.cfg.use_cctv and self.cctv is not None:
            self.cctv.load_state_dict(self.onboard.state_dict())
        self.load_relevance_head(path)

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

    def backbone(self, tokens: torch.Tensor, slices: dict) -> torch.Tensor:
        x = tokens
        mask = self.attention_mask(slices, x.shape[1], x.device)
        for blk in self.blocks[:-1]:
            x = blk(x, None, mask)
        # Only the action tokens are read out, so the last block computes just their outputs: the same
        # result for a fraction of that block's cost (the CCTV tokens make up most of the sequence).
        x = self.blocks[-1](x, slices["action"], mask)
        a = self.head(self.ln_f(x)).squeeze(-1)  # (B, 4H)
        return a.view(-1, self.cfg.horizon, 4)

    def forward(self, onboard, goal, lang, cctv=None) -> torch.Tensor:
        """Predicted waypoints (B, H, 4): x forward, y left, cos, sin of the yaw, in the robot frame."""
        tokens, slices = self.embed_tokens(onboard, goal, lang, cctv)
        return self.backbone(tokens, slices)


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
    lcfg = LoraConfig(r=cfg.lora_rank, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                      target_modules=lora_targets(model), modules_to_save=new_trainable_modules(model))
    peft_model = get_peft_model(model, lcfg)
    # The CCTV branch's position and view embeddings are new: train them in full.
    for name, p in peft_model.named_parameters():
        if any(k in name for k in ("cctv_pos", "view_emb", "relevance_emb")):
            p.requires_grad_(True)
    return peft_model


__all__ = ["InfraVLAConfig", "InfraVLAPolicy", "waypoint_loss", "wrap_lora", "lora_targets"]

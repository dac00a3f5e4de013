"""The binding probe: can our token backbone tell *which ceiling view shows the named object*?

The feasibility study found this decision to be the crux: token-transformer readouts over CCTV
tokens stayed at chance in every variant tried. This probe isolates it, read top to bottom:
1. render the four ceiling views of many semantic scenes at the start pose (robot in view);
2. encode them once with a *frozen* vision encoder (pooled 2 x 2 to 64 tokens per view, as the
   policy does) and embed the four instructions with the frozen language encoder;
3. train the policy's own token machinery (token projector, view and position embeddings, two
   transformer blocks, a query token) to predict the target's aisle from [language, CCTV tokens, query];
4. report held-out accuracy per step, with the aligned encoder and, as a control, the same
   architecture with an untrained encoder (chance is 25 %), and zero-shot with unseen synonyms.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm import tqdm

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.policy import language
from infravla.policy.modeling_infravla import Block, similarity_init
from infravla.policy.vision import (
    SHIPPED_VISION,
    AlignmentHead,
    PatchEncoder,
    VisionConfig,
    images_to_tensor,
    load_vision_state,
)
from infravla.tasks import generators as gen

# The report's variants: the method, then one control for each of its two parts (encoder, attention
# init) and the two query-token readouts.
VARIANTS = (
    "aligned_encoder",
    "untrained_encoder",
    "aligned_encoder_no_similarity_init",
    "aligned_encoder_query_token",
    "aligned_encoder_instructed_query_token",
)


@dataclass
class BindingConfig:
    train_scenes: int = 600
    """Semantic scenes rendered for training the readout."""
    test_scenes: int = 100
    """Held-out scenes rendered for measuring accuracy."""
    steps: int = 400
    """Training steps of each variant."""
    batch: int = 32
    """Samples per training step."""
    lr: float = 1e-3
    """Learning rate (AdamW)."""
    d_model: int = 128
    """Width of the readout's tokens (channels)."""
    n_layers: int = 2
    """Number of transformer blocks in the readout."""
    seed: int = 0
    """Random seed (scenes, initialisation and batches)."""
    similarity_init: bool = True
    """Initialise the first attention layer to attend by token similarity."""
    similarity_gain: float = 2.0
    """Scale of that similarity initialisation (attention scores ~ gain^2 x token inner product)."""
    # Where the answer is read: "language" (at the instruction token), "query" (a query token of
    # learned content, like a zero action token) or "instructed_query" (a query token that carries the
    # instruction's embedding, as the policy's action tokens do).
    readout: str = "language"
    """Token the answer is read at: "language" (instruction), "query" (learned) or "instructed_query"."""


def load_vision(path: str | Path = SHIPPED_VISION, cfg: VisionConfig | None = None):
    enc_state, align_state = load_vision_state(path)
    enc, head = PatchEncoder(cfg), AlignmentHead(cfg or VisionConfig())
    enc.load_state_dict(enc_state)
    head.load_state_dict(align_state)
    return enc.eval(), head.eval()


def render_scenes(n: int, seed: int, stream: int, progress: bool):
    """(n, 4, H, W, 3) ceiling views at the start pose and (n, 4) aisle index of each object kind."""
    from infravla.sim.world import Warehouse

    world = Warehouse()
    views, aisles = [], []
    for i in tqdm(range(n), desc="render scenes", disable=not progress):
        objs = gen.semantic_scene(gen.rng_for(seed, i, stream=stream))
        sc = gen.semantic_scenarios(objs, "probe")[0]
        world.load(sc)
        views.append(world.render_cctv())
        by_kind = {o.kind: fp.AISLE_NAMES.index(fp.aisle_at(o.x, o.y)) for o in objs}
        aisles.append([by_kind[k] for k in geo.OBJECT_KINDS])
    world.close()
    return np.stack(views), np.array(aisles)


@torch.no_grad()
def encode(enc: PatchEncoder, head: AlignmentHead, views: np.ndarray) -> torch.Tensor:
    out = []
    for i in range(0, len(views), 16):
        v = views[i : i + 16]
        f = F.avg_pool2d(enc(images_to_tensor(v)), 2)
        out.append(head.proj(f.flatten(2).transpose(1, 2)).view(len(v), v.shape[1], -1, head.proj.out_features))
    return torch.cat(out)  # (n, 4, 64, 384)


class AisleReadout(nn.Module):
    """The policy's token machinery with a query token and a 4-way aisle head."""

    def __init__(self, cfg: BindingConfig, n_views: int = 4, tokens_per_view: int = 64, text_dim: int = 384):
        super().__init__()
        d = cfg.d_model
        self.proj = nn.Sequential(nn.LayerNorm(text_dim), nn.Linear(text_dim, d))
        self.pos = nn.Parameter(torch.randn(tokens_per_view, d) * 0.02)
        self.view = nn.Parameter(torch.randn(n_views, d) * 0.02)
        self.type_emb = nn.Parameter(torch.randn(3, d) * 0.02)
        self.blocks = nn.ModuleList(Block(d, 4, 2.0) for _ in range(cfg.n_layers))
        self.out = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 4))
        if cfg.readout not in ("language", "query", "instructed_query"):
            raise ValueError(f"unknown readout {cfg.readout!r}")
        self.readout = cfg.readout
        if cfg.similarity_init:
            similarity_init(self.blocks[0].attn, cfg.similarity_gain)

    def forward(self, cells: torch.Tensor, lang: torch.Tensor) -> torch.Tensor:
        b, n, t, _ = cells.shape
        c = (self.proj(cells) + self.pos + self.view[:, None] + self.type_emb[0]).reshape(b, n * t, -1)
        lt = self.proj(lang)[:, None]
        query = self.type_emb[2].expand(b, 1, -1) + (lt if self.readout == "instructed_query" else 0)
        x = torch.cat([lt + self.type_emb[1], c, query], 1)
        for blk in self.blocks:
            x = blk(x)
        return self.out(x[:, 0 if self.readout == "language" else -1])


def _instructions(words: list[str]) -> torch.Tensor:
    return torch.from_numpy(language.embed([f"move toward the {w}" for w in words]))


# The ceiling camera of each view looks along this aisle (NW->WN, NE->EN, SW->WS, SE->ES).
VIEW_AISLE = np.array([fp.AISLE_NAMES.index(c[1] + c[0]) for c in fp.CAMERA_NAMES])


@torch.no_grad()
def similarity_readout(cells: torch.Tensor, aisles: np.ndarray, words: list[str] | None = None, top: int = 1) -> float:
    """No training at all: the aisle of the view whose ``top`` tokens are most similar (mean cosine) to the
    instruction naming each object kind by ``words`` (default: the four training names)."""
    return float(np.mean(similarity_readout_per_word(cells, aisles, words, top)))


@torch.no_grad()
def similarity_readout_per_word(
    cells: torch.Tensor, aisles: np.ndarray, words: list[str] | None = None, top: int = 1
) -> list[float]:
    """``similarity_readout`` for each of the four object kinds (in ``geometry.OBJECT_KINDS`` order)."""
    words = words or [geo.OBJECT_NAMES[k] for k in geo.OBJECT_KINDS]
    bank = _instructions(words)
    n, v, t, _ = cells.shape
    cn = F.normalize(cells, dim=-1).flatten(1, 2)  # (n, views * tokens, D)
    out = []
    for k in range(4):
        score = (cn @ bank[k]).view(n, v, t).topk(top, -1).values.mean(-1)  # (n, views)
        out.append(float((VIEW_AISLE[score.argmax(1).numpy()] == aisles[:, k]).mean()))
    return out


def train_readout(cfg: BindingConfig, cells_tr, aisles_tr, cells_te, aisles_te, progress: bool):
    torch.manual_seed(cfg.seed)
    model = AisleReadout(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    canon = _instructions([geo.OBJECT_NAMES[k] for k in geo.OBJECT_KINDS])
    syn = [_instructions([gen.SYNONYMS[k][s] for k in geo.OBJECT_KINDS]) for s in (0, 1)]
    g = torch.Generator().manual_seed(cfg.seed)
    at = torch.from_numpy(aisles_tr)
    curve = []

    @torch.no_grad()
    def accuracy(bank) -> float:
        model.eval()
        hits = []
        for k in range(4):
            pred = model(cells_te, bank[k].expand(len(cells_te), -1)).argmax(-1)
            hits.append((pred.numpy() == aisles_te[:, k]).mean())
        model.train()
        return float(np.mean(hits))

    for step in tqdm(range(cfg.steps), desc="train aisle readout", disable=not progress):
        idx = torch.randint(len(cells_tr), (cfg.batch,), generator=g)
        kind = torch.randint(4, (cfg.batch,), generator=g)
        logits = model(cells_tr[idx], canon[kind])
        loss = F.cross_entropy(logits, at[idx, kind])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 25 == 0 or step == cfg.steps - 1:
            curve.append(
                {"step": step + 1, "loss": round(float(loss.detach()), 4), "test_accuracy": round(accuracy(canon), 4)}
            )
    return {
        "curve": curve,
        "test_accuracy": accuracy(canon),
        "synonym1_accuracy": accuracy(syn[0]),
        "synonym2_accuracy": accuracy(syn[1]),
        "first_step_above_90pct": next((c["step"] for c in curve if c["test_accuracy"] >= 0.9), None),
    }


def run(
    cfg: BindingConfig, out_dir: str | Path, vision_path: str | Path = SHIPPED_VISION, progress: bool = True
) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    v_tr, a_tr = render_scenes(cfg.train_scenes, cfg.seed, stream=41, progress=progress)
    v_te, a_te = render_scenes(cfg.test_scenes, cfg.seed, stream=43, progress=progress)
    report = {"config": asdict(cfg), "vision": str(vision_path)}
    torch.manual_seed(cfg.seed)
    control = (PatchEncoder().eval(), AlignmentHead(VisionConfig()).eval())
    features = {"aligned": load_vision(vision_path), "untrained": control}
    variants = tuple(
        zip(
            VARIANTS,
            ("aligned", "untrained", "aligned", "aligned", "aligned"),
            (
                cfg,
                cfg,
                replace(cfg, similarity_init=False),
                replace(cfg, readout="query"),
                replace(cfg, readout="instructed_query"),
            ),
        )
    )
    cache = {}
    for name, feat, vcfg in variants:
        if feat not in cache:
            enc, head = features[feat]
            cache[feat] = (encode(enc, head, v_tr), encode(enc, head, v_te))
        tr, te = cache[feat]
        report[name] = train_readout(vcfg, tr, a_tr, te, a_te, progress)
        report[name]["similarity_readout_accuracy"] = similarity_readout(te, a_te)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    (out / "binding_probe.json").write_text(json.dumps(report, indent=2) + "\n")
    return report

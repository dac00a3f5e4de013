"""Fine-tuning a policy on a demonstration dataset, read top to bottom (paper §III-C, Table I).

1. open the dataset's training split; weight the frames so the counterfactual snippets take the
   Table I share of the sampling mass (or their natural share without upsampling);
2. build the policy: from a checkpoint or fresh; add the CCTV branch (initialised from the on-board
   encoder and projector) if asked; wrap it with LoRA if asked;
3. AdamW on the waypoint loss (MSE + 0.1 x smoothness), logging the training loss and the validation
   loss overall and on snippet frames (the paper's diagnostic: 8.9x without upsampling, 0.3x with);
4. every ``save_every`` steps write a resumable state (weights and optimizer, safetensors + JSON);
   at the end the merged policy, its learning curve as JSON and PNG.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from infravla.data.snippets import UPSAMPLED_SHARE
from infravla.data.store import ConcatFrames, Dataset
from infravla.errors import ConfigError, check_types, require
from infravla.files import atomic_path
from infravla.floorplan import wrap_angle
from infravla.plotting import plot_learning_curve
from infravla.policy.checkpoint import load_policy, save_policy
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.inputs import goal_features, instruction_features, to_tensors
from infravla.policy.modeling_infravla import InfraVLAPolicy, waypoint_loss, wrap_lora
from infravla.policy.vision import SHIPPED_VISION
from infravla.tasks.scenario import Scenario
from infravla.train.aliases import AliasTable, PhrasingTable
from infravla.train.scalars import ScalarLog
from infravla.train.stems import encode_dataset


@dataclass
class TrainConfig:
    """One training run: the data, the policy and how it is fitted. Every field is a command-line option
    of ``infravla train`` (``--steps 200``, ``--policy.d-model 64``), whose defaults come from ``--config``."""

    about: str = ""
    """what this run is (shown by infravla checkpoints)"""
    data: str = ""
    """the demonstration dataset folder (infravla datagen)"""
    steps: int = 1000
    """optimizer steps"""
    batch: int = 30
    """frames per step (the paper's 30)"""
    lr: float = 1e-4
    """learning rate (the paper's 1e-4; the peak when a schedule decays it)"""
    # A constant rate left our 1500-step runs still halving their loss every few hundred steps.
    schedule: str = "constant"
    """'constant', or 'cosine': a linear warm-up over warmup steps, then a cosine decay to zero at steps"""
    warmup: int = 0
    """warm-up steps of the cosine schedule"""
    seed: int = 0
    """seed of the initialisation, the frame sampling and the augmentations"""
    upsample: bool = True
    """give the counterfactual snippets snippet_share of the sampling mass (the paper's recipe)"""
    snippet_share: float | None = None
    """the snippets' share of the sampling mass (None: Table I's share for the dataset's task)"""
    # Decision frames are those before their pair's split, where mainly the ceiling views tell the two
    # trajectories apart.
    decision_share: float | None = None
    """the share for the snippets' decision frames, taken out of the snippet share (None: their natural share)"""
    # Each sampled decision frame is batched with the same step of its pair's other trajectory, and the
    # difference of the two predictions is fitted to the difference of the two labels. The pair's on-board
    # views are nearly the same there, so this difference is what the ceiling views must explain; the
    # plain waypoint loss sees it only beside the common driving error, which dominates these frames.
    pair_weight: float = 0.0
    """weight of the counterfactual difference loss (not the paper's recipe; 0: off)"""
    init: str | None = None
    """the checkpoint to start from: a shipped name or a folder (None: a fresh policy)"""
    vision_init: str | None = "shipped"
    """a fresh policy's encoders: 'shipped' (the aligned encoder), a safetensors file, or None"""
    lora: bool = True
    """fine-tune with LoRA adapters (the paper's rank 16, alpha 8), merged into the saved policy"""
    smooth_weight: float = 0.1
    """weight of the waypoint smoothness term beside the MSE (the paper's 0.1)"""
    val_every: int = 250
    """steps between validation losses"""
    val_frames: int = 240
    """validation frames per evaluation of the loss"""
    save_every: int = 500
    """steps between resumable states"""
    # With init, only the fields set differently from InfraVLAConfig's defaults change the checkpoint's
    # configuration (the extension switches, EXTENSION_FIELDS); use_cctv always applies.
    policy: InfraVLAConfig = field(default_factory=InfraVLAConfig)
    """the policy: a fresh one is built from it; with init, its non-default fields change the checkpoint's"""
    # The base policy's on-board pretraining goals: a language goal while the named object is in the
    # on-board view and otherwise a pose goal relabelled in hindsight to where the trajectory ends.
    goals: str = "scenario"
    """'scenario': each frame's own goal (instruction or goal pose); 'base': the base policy's goals"""
    # A list of recovery datasets (not the paper's recipe) shares the recovery share between them in
    # proportion to their frames, as one dataset would.
    recovery: str | list[str] | None = None
    """stage 2 (paper III-D): the recovery dataset(s) from infravla mine-recovery"""
    mix: list[float] | None = None
    """stage 2: shares of (snippets, other frames, recovery frames); Table I: semantic 0.8 0 0.2, spatial 0.5 0 0.5"""
    # Four names alone let the language token's projection fit four points, and an unseen synonym then
    # falls wherever; noise makes it fit the names' neighbourhoods.
    instruction_noise: float = 0.0
    """std of Gaussian noise on each training instruction embedding, renormalised (0: off, the paper)"""
    instruction_aliases: float = 0.0
    """share of training instructions naming the object by an alias (train.aliases; 0: off, the paper)"""
    # The phrasings are train.aliases.TRAINING_PHRASINGS (and a typo variant of each), so the policy
    # follows instructions as people type them (held-out splits phrasing and phrasing-blind). With it,
    # instruction_aliases is the share of those phrasings that name the object by an alias.
    instruction_phrasings: float = 0.0
    """share of training instructions rephrased (0: off, the paper's one template)"""

    def __post_init__(self):
        if isinstance(self.policy, dict):  # as read from a config file
            try:
                self.policy = InfraVLAConfig.from_dict(self.policy)
            except ConfigError as e:
                raise ConfigError(f"policy.{e}") from None
        check_types(self)
        for name in ("steps", "batch", "val_every", "val_frames", "save_every"):
            require(getattr(self, name) >= 1, name, getattr(self, name), "must be at least 1")
        require(self.lr > 0, "lr", self.lr, "must be a learning rate > 0")
        require(self.smooth_weight >= 0, "smooth_weight", self.smooth_weight, "must be >= 0")
        require(self.goals in ("scenario", "base"), "goals", self.goals, "is not one of 'scenario', 'base'")
        if self.mix is not None:
            require(
                len(self.mix) == 3 and all(m >= 0 for m in self.mix) and sum(self.mix) > 0,
                "mix",
                self.mix,
                "must be three shares >= 0 (snippets, other frames, recovery), not all zero",
            )
        if not (math.isfinite(self.instruction_phrasings) and 0 <= self.instruction_phrasings <= 1):
            raise ValueError(f"instruction_phrasings: {self.instruction_phrasings!r} must be a share in [0, 1]")
        if not (math.isfinite(self.instruction_aliases) and 0 <= self.instruction_aliases <= 1):
            raise ValueError(f"instruction_aliases: {self.instruction_aliases!r} must be a share in [0, 1]")
        if not (math.isfinite(self.instruction_noise) and self.instruction_noise >= 0):
            raise ValueError(f"instruction_noise: {self.instruction_noise!r} must be a finite number >= 0")
        if self.schedule not in ("constant", "cosine"):
            raise ValueError(f"schedule: {self.schedule!r} is not one of 'constant', 'cosine'")
        if self.decision_share is not None:
            if not (self.upsample and self.mix is None):
                raise ValueError("decision_share needs upsample: true and no mix (it splits the snippet share)")
            if not (math.isfinite(self.decision_share) and 0 < self.decision_share < 1):
                raise ValueError(f"decision_share: {self.decision_share!r} must be a share in (0, 1)")
        if not (math.isfinite(self.pair_weight) and self.pair_weight >= 0):
            raise ValueError(f"pair_weight: {self.pair_weight!r} must be a finite number >= 0")
        if not 0 <= self.warmup < max(1, self.steps):
            raise ValueError(f"warmup: {self.warmup} must lie in [0, steps = {self.steps})")

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown training config fields: {unknown}")
        return cls(**d)


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The rate of (0-based) ``step``: a pure function of the step, so resuming needs no scheduler state."""
    if cfg.schedule == "constant":
        return cfg.lr
    if cfg.schedule != "cosine":
        raise ValueError(f"unknown schedule {cfg.schedule!r}: use 'constant' or 'cosine'")
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    span = max(1, cfg.steps - cfg.warmup)
    return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - cfg.warmup) / span)))


def noisy_instructions(lang: torch.Tensor, std: float, rng: np.random.Generator) -> torch.Tensor:
    """Instruction embeddings moved by Gaussian noise of ``std`` per dimension and renormalised to unit
    norm; rows without an instruction (zeros: a pose goal) stay zero."""
    has = lang.norm(dim=1, keepdim=True) > 0
    noise = torch.from_numpy(rng.standard_normal(tuple(lang.shape)).astype(np.float32)) * std
    moved = lang + noise
    moved = moved / moved.norm(dim=1, keepdim=True).clamp_min(1e-8)
    return torch.where(has, moved, lang)


def pair_difference_loss(pred_a, pred_b, target_a, target_b) -> torch.Tensor:
    """Squared error of the predicted difference between two counterfactual frames against their labels'
    difference, summed over each waypoint's components and averaged over waypoints and pairs, as the
    waypoint loss is."""
    return (((pred_a - pred_b) - (target_a - target_b)) ** 2).sum(-1).mean(-1).mean()


def sampling_weights(snippet: np.ndarray, share: float | None) -> np.ndarray:
    """Per-frame weights giving snippet frames ``share`` of the mass (None: uniform)."""
    w = np.ones(len(snippet))
    n_s = int(snippet.sum())
    if share is not None and 0 < n_s < len(snippet):
        w[snippet] = share * (len(snippet) - n_s) / ((1 - share) * n_s)
    return w / w.sum()


def object_in_view(
    scenario: Scenario, pose, fov_deg: float = 90.0, far_m: float = 10.0, margin_deg: float = 5.0
) -> bool:
    """Whether the named object's centre lies in the on-board camera's field of view with no shelf between."""

    if scenario.task != "semantic" or scenario.target is None:
        return False
    o = scenario.target_object()
    x, y, yaw = (float(v) for v in pose)
    dx, dy = o.x - x, o.y - y
    dist = math.hypot(dx, dy)
    if dist > far_m or abs(wrap_angle(math.atan2(dy, dx) - yaw)) > math.radians(fov_deg / 2 - margin_deg):
        return False
    t = np.linspace(0.0, 1.0, max(2, int(dist / 0.1)))
    return bool(np.all(scenario.obstacles().shelf_distance(x + t * dx, y + t * dy) > 0.0))


def mixture_weights(groups: list[np.ndarray], shares: list[float]) -> np.ndarray:
    """Per-frame weights giving each (boolean) frame group its share of the sampling mass."""
    if len(groups) != len(shares) or min(shares) < 0 or sum(shares) <= 0:
        raise ValueError(f"mix needs {len(groups)} non-negative shares, got {shares}")
    w = np.zeros(len(groups[0]))
    live = [(g, s) for g, s in zip(groups, shares) if s > 0]
    empty = [i for i, (g, s) in enumerate(zip(groups, shares)) if s > 0 and not g.any()]
    if empty:
        raise ValueError(f"mix gives a share to frame group(s) {empty} that have no frames")
    for g, s in live:
        w[g] = s / g.sum()
    return w / w.sum()


def frame_weights(cfg: TrainConfig, ds: ConcatFrames) -> np.ndarray:
    """The sampling distribution over the training frames: Table I's mixture (stage 2), the upsampled
    snippet share (stage 1), optionally with the decision frames' own share, or uniform."""
    if cfg.mix is not None:
        snip = ds.snippet & (ds.source == 0)
        return mixture_weights([snip, ~ds.snippet & (ds.source == 0), ds.source >= 1], cfg.mix)
    if cfg.recovery:
        raise ValueError("a recovery dataset needs mix: [snippets, other, recovery] shares")
    share = (cfg.snippet_share if cfg.snippet_share is not None else UPSAMPLED_SHARE[ds.task]) if cfg.upsample else None
    if cfg.decision_share is None:
        return sampling_weights(ds.snippet, share)
    if not cfg.decision_share < share:
        raise ValueError(f"decision_share {cfg.decision_share} must be below the snippet share {share}")
    return mixture_weights(
        [ds.decision, ds.snippet & ~ds.decision, ~ds.snippet],
        [cfg.decision_share, share - cfg.decision_share, 1 - share],
    )


class FrameBatcher:
    """Collates the frames of a ``ConcatFrames`` into policy inputs; goal and instruction features cached per frame.

    ``stems``: per-frame stem features from ``train.stems.encode_dataset``, one dict per part of ``ds``, used
    instead of images. Kept per part and gathered per batch: concatenating them would hold the demonstration
    part's features twice (9.3 GB each on a 528-scene spatial set).
    """

    def __init__(self, ds: ConcatFrames, use_cctv: bool, goals: str = "scenario", stems: list[dict] | None = None):
        if goals not in ("scenario", "base"):
            raise ValueError(f"goals must be 'scenario' or 'base', not {goals!r}")
        if stems is not None and len(stems) != len(ds.parts):
            raise ValueError(f"stems for {len(stems)} parts, the frames have {len(ds.parts)}")
        self.ds, self.use_cctv, self.goals, self.stems = ds, use_cctv, goals, stems
        self._scenarios: dict = {}
        self._end_pose: dict = {}
        self._goals: dict = {}

    def _scenario(self, frame: dict) -> Scenario:
        key = (frame["source"], frame["scene"], frame["traj"])
        if key not in self._scenarios:
            self._scenarios[key] = Scenario.from_json(frame["scenario"])
        return self._scenarios[key]

    def _goal(self, f: dict, sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
        key = (f["source"], f["scene"], f["traj"], f["t"])
        if key not in self._goals:
            self._goals[key] = self._compute_goal(f, sc)
        return self._goals[key]

    def _compute_goal(self, f: dict, sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
        if self.goals == "scenario":
            return goal_features(f["pose"], sc.goal.as_array() if sc.goal else None), instruction_features(
                sc.instruction
            )
        if object_in_view(sc, f["pose"]):
            return goal_features(f["pose"], None), instruction_features(sc.instruction)
        key = (f["source"], f["scene"], f["traj"])
        if key not in self._end_pose:
            self._end_pose[key] = self.ds.trajectory_poses(*key)[-1]
        return goal_features(f["pose"], self._end_pose[key]), instruction_features(None)

    def __call__(self, idx) -> tuple:
        frames = [self.ds.frame(int(k), images=self.stems is None) for k in idx]
        goal, lang, wp, snip = [], [], [], []
        for f in frames:
            g, lt = self._goal(f, self._scenario(f))
            goal.append(g)
            lang.append(lt)
            wp.append(f["waypoints"])
            snip.append(f["snippet"])
        if self.stems is not None:
            ix = np.asarray(idx, np.int64)
            ob = self._gather("onboard", ix)
            cctv = self._gather("cctv", ix) if self.use_cctv else None
            x = (ob, torch.from_numpy(np.stack(goal)), torch.from_numpy(np.stack(lang)), cctv)
        else:
            x = to_tensors(
                np.stack([f["onboard"] for f in frames]),
                np.stack(goal),
                np.stack(lang),
                np.stack([f["cctv"] for f in frames]) if self.use_cctv else None,
            )
        return x, torch.from_numpy(np.stack(wp)), np.array(snip)

    def _gather(self, key: str, ix: np.ndarray) -> torch.Tensor:
        """The cached features of frames ``ix`` (indices into ``ds``), as float32."""
        if len(self.stems) == 1:
            return self.stems[0][key][torch.from_numpy(ix)].float()
        src = self.ds.source[ix]
        first = self.stems[0][key]
        out = torch.empty((len(ix), *first.shape[1:]), dtype=first.dtype)
        for i, part in enumerate(self.stems):
            m = src == i
            if m.any():
                out[torch.from_numpy(m)] = part[key][torch.from_numpy(ix[m] - self.ds.offsets[i])]
        return out.float()


# Fields a fine-tuning config may set on top of an initial checkpoint: how the CCTV branch is added
# (Table VI switches) and how LoRA adapts it. Anything else would change the pretrained weights' shapes.
EXTENSION_FIELDS = {
    "instruction_vocabulary",  # inference-time grounding only: no weights
    "cctv_tokens_per_view",
    "shared_cctv_encoder",
    "cctv_first",
    "n_cctv",
    "camera_embedding",
    "robot_pose",  # adds the pose MLP (zero at first), trained in full; a checkpoint that has it keeps it
    "freeze_onboard_encoder",
    "freeze_encoder_and_backbone",
    "freeze_vision_stem",
    "lora_rank",
    "lora_alpha",
    "lora_dropout",
    "cctv_relevance",
    "causal",
    "instruction_in_backbone",
    "cctv_read_only",
    "cctv_readers",  # which tokens read the CCTV tokens: no weights
    "cctv_stem",
}
STRUCTURAL = {
    "cctv_tokens_per_view",
    "shared_cctv_encoder",
    "n_cctv",
    "camera_embedding",
    "cctv_relevance",
    "cctv_stem",
}


def _apply_extension_switches(model, overrides: dict) -> None:
    bad = sorted(set(overrides) - EXTENSION_FIELDS)
    if bad:
        raise ValueError(
            f"policy fields {bad} cannot change on an initial checkpoint (allowed: {sorted(EXTENSION_FIELDS)})"
        )
    if model.cfg.use_cctv:
        clash = sorted(k for k in set(overrides) & STRUCTURAL if overrides[k] != getattr(model.cfg, k))
        if clash:
            raise ValueError(f"the initial checkpoint already has its CCTV branch: {clash} cannot change")
    had_pose = model.cfg.robot_pose
    for k, v in overrides.items():
        setattr(model.cfg, k, tuple(v) if isinstance(v, list) else v)
    if model.cfg.robot_pose and not had_pose:
        model.add_robot_pose()


def policy_changes(cfg: TrainConfig) -> dict:
    """With ``init``: the policy fields the config sets differently from ``InfraVLAConfig``'s defaults,
    which change the checkpoint's configuration (``use_cctv`` aside: it always applies)."""
    default = InfraVLAConfig().to_dict()
    return {k: v for k, v in cfg.policy.to_dict().items() if k != "use_cctv" and v != default[k]}


def build_policy(cfg: TrainConfig):
    if cfg.init:
        model, _ = load_policy(cfg.init)
        model.train()
        _apply_extension_switches(model, policy_changes(cfg))
        if cfg.policy.use_cctv and not model.cfg.use_cctv:
            model.add_cctv()
            model.load_cctv_stage0(SHIPPED_VISION)
        elif model.cfg.use_cctv and not cfg.policy.use_cctv:
            raise ConfigError(f"policy.use_cctv: false, but the initial checkpoint {cfg.init} reads CCTV views")
    else:
        model = InfraVLAPolicy(InfraVLAConfig.from_dict(cfg.policy.to_dict()))  # a copy: the model changes it
        if cfg.vision_init:
            path = SHIPPED_VISION if cfg.vision_init == "shipped" else Path(cfg.vision_init)
            model.load_aligned_vision(path)
    if model.cfg.freeze_vision_stem:
        model.freeze_stems()
    return wrap_lora(model) if cfg.lora else model


def _save_resume(out: Path, step: int, model, opt, curve) -> None:
    from safetensors.torch import save_file

    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    osd = opt.state_dict()
    for i, st in osd["state"].items():
        for key, v in st.items():
            tensors[f"opt.{i}.{key}"] = torch.as_tensor(v).detach().contiguous()
    meta = {"step": step, "param_groups": osd["param_groups"], "curve": curve}
    # both written before either replaces its file, so the pair changes together (as near as renames allow)
    with atomic_path(out / "resume.safetensors") as tw, atomic_path(out / "resume.json") as tj:
        save_file(tensors, str(tw))
        tj.write_text(json.dumps(meta))


def _load_resume(out: Path, model, opt) -> tuple[int, list]:
    from safetensors.torch import load_file

    if not (out / "resume.json").exists():
        return 0, []
    meta = json.loads((out / "resume.json").read_text())
    t = load_file(str(out / "resume.safetensors"))
    model.load_state_dict({k[6:]: v for k, v in t.items() if k.startswith("model.")})
    state: dict = {}
    for k, v in t.items():
        if k.startswith("opt."):
            _, i, key = k.split(".", 2)
            state.setdefault(int(i), {})[key] = v
    opt.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    return int(meta["step"]), meta["curve"]


def train(cfg: TrainConfig, out_dir: str | Path, progress: bool = True) -> dict:
    """Train a policy on ``cfg.data`` (and ``cfg.recovery``) into ``out_dir``: the policy, its LoRA adapters,
    the learning curve (JSON, PNG and a Rerun recording of the scalars). A run that finds a resume point
    in ``out_dir`` continues from it and ends with the same weights as an uninterrupted one."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    parts, val = _training_data(cfg)
    ds = ConcatFrames(parts)
    weights = frame_weights(cfg, ds)
    model = build_policy(cfg)
    base = model.base_model.model if cfg.lora else model
    _cameras_of_the_data(base, parts[0])
    batcher, val_batcher = _batchers(cfg, base, parts, ds, val, progress)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    start, curve = _load_resume(out, model, opt)
    augment = _instruction_augmentation(cfg)
    val_idx = rng.choice(len(val), min(cfg.val_frames, len(val)), replace=False) if len(val) else None
    # Scalars where people watch training: `rerun runs/X/train.rrd` follows a run in progress (a resumed
    # run rewrites the file from its recorded curve first).
    scalars = ScalarLog(out / "train.rrd")
    for rec in curve:
        scalars.log(**rec)
    t0 = time.perf_counter()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, desc="train", disable=not progress)
    for step in bar:
        step_rng = np.random.default_rng([cfg.seed, step])  # resumable: step k draws the same batch
        idx = step_rng.choice(len(ds), cfg.batch, p=weights)
        # counterfactual partners ride along in the same batch, after the drawn frames
        paired = np.flatnonzero(ds.partner[idx] >= 0) if cfg.pair_weight > 0 else np.zeros(0, np.int64)
        x, target, _ = batcher(np.concatenate([idx, ds.partner[idx[paired]]]))
        x = (*x[:2], augment(x[2], step_rng), *x[3:])
        lr = learning_rate(cfg, step)
        loss = _optimise(model, opt, cfg, lr, x, target, len(idx), paired)
        rec = {"step": step + 1, "loss": round(loss, 5)}
        if val_batcher is not None and ((step + 1) % cfg.val_every == 0 or step + 1 == cfg.steps):
            rec.update(_validate(model, val_batcher, val_idx, cfg.smooth_weight))
        curve.append(rec)
        scalars.log(**rec, lr=lr)
        bar.set_postfix(loss=f"{rec['loss']:.4f}")
        if (step + 1) % cfg.save_every == 0 and step + 1 < cfg.steps:
            _save_resume(out, step + 1, model, opt, curve)
            plot_learning_curve(curve, out / "curve.png")  # the picture so far
    scalars.close()
    _save_trained(cfg, model, ds.task, curve, out)
    return {
        "out": str(out),
        "steps": cfg.steps,
        "seconds_this_run": round(time.perf_counter() - t0, 1),
        "final": curve[-1] if curve else {},
        "use_cctv": base.cfg.use_cctv,
    }


def _cameras_of_the_data(model, ds: Dataset) -> None:
    """Hand a CCTV policy the cameras the dataset was recorded with (its facility's), before any frame is
    encoded: a "pose" policy's tokens carry them; an "index" policy must read exactly that many views."""
    if not model.cfg.use_cctv:
        return
    from infravla import floorplan as fp

    views = int(ds.trajectory(0)["cctv"].shape[1]) if len(ds.trajectories) else 0
    if model.cfg.camera_embedding == "index":
        if views > model.cfg.n_cctv:
            raise ConfigError(
                f"policy.n_cctv: {model.cfg.n_cctv} views by position, but the data has {views} ceiling views "
                '(set policy.n_cctv to match, or policy.camera_embedding to "pose")'
            )
        return
    cams = fp.load_facility(ds.meta.get("facility", fp.DEFAULT_FACILITY)).cameras
    if views != len(cams):
        raise ConfigError(f"{ds.root}: its {views} ceiling views do not match its facility's {len(cams)} cameras")
    model.set_cameras(cams)


def _training_data(cfg: TrainConfig) -> tuple[list[Dataset], Dataset]:
    """The datasets a run trains on (the demonstrations' train split, then each recovery set) and the
    demonstrations' validation split."""
    demos = Dataset(cfg.data, split="train")
    if len(demos) == 0:
        raise ValueError(f"{cfg.data}: the training split has no frames")
    parts = [demos]
    for path in [cfg.recovery] if isinstance(cfg.recovery, str) else cfg.recovery or []:
        rec = Dataset(path)
        if rec.meta.get("kind") != "recovery":
            raise ValueError(f"{path}: not a recovery dataset (infravla mine-recovery writes one)")
        here, there = (d.meta.get("facility", "paper") for d in (demos, rec))
        if here != there:  # its frames would carry another hall's cameras
            raise ValueError(f"{path}: recovery data mined in facility {there}, the demonstrations are in {here}")
        parts.append(rec)
    return parts, Dataset(cfg.data, split="val")


def _batchers(cfg: TrainConfig, base, parts: list, ds: ConcatFrames, val: Dataset, progress: bool):
    """Training and validation batchers; with a frozen stem both read its features, computed once."""
    use_cctv = base.cfg.use_cctv
    stems = None
    if base.cfg.freeze_vision_stem:
        stems = [
            encode_dataset(base, p, "train" if i == 0 else None, use_cctv, progress=progress)
            for i, p in enumerate(parts)
        ]
    batcher = FrameBatcher(ds, use_cctv, cfg.goals, stems)
    val_batcher = _val_batcher(base, val, use_cctv, cfg.goals, progress) if len(val) else None
    return batcher, val_batcher


def _instruction_augmentation(cfg: TrainConfig):
    """``augment(instructions, step_rng)``: the training-time rewrites of a batch's instruction embeddings
    (other phrasings or object aliases, then noise), each drawn from the step's generator."""
    phrasings = PhrasingTable() if cfg.instruction_phrasings > 0 else None
    aliases = AliasTable() if phrasings is None and cfg.instruction_aliases > 0 else None

    def augment(instructions, step_rng):
        if phrasings is not None:
            instructions = phrasings.apply(instructions, cfg.instruction_phrasings, cfg.instruction_aliases, step_rng)
        elif aliases is not None:
            instructions = aliases.apply(instructions, cfg.instruction_aliases, step_rng)
        if cfg.instruction_noise > 0:
            instructions = noisy_instructions(instructions, cfg.instruction_noise, step_rng)
        return instructions

    return augment


def _optimise(model, opt, cfg: TrainConfig, lr: float, x, target, b: int, paired) -> float:
    """One optimiser step on a batch whose first ``b`` frames were drawn and whose rest are the partners
    of the frames at ``paired``; returns the loss."""
    for g in opt.param_groups:
        g["lr"] = lr
    model.train()
    pred = model(*x)
    loss = waypoint_loss(pred[:b], target[:b], cfg.smooth_weight)
    if len(paired):
        loss = loss + cfg.pair_weight * pair_difference_loss(pred[paired], pred[b:], target[paired], target[b:])
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def _save_trained(cfg: TrainConfig, model, task: str, curve: list, out: Path) -> None:
    """The finished run: the adapters alone (peft's format), the merged policy, the curve and its plot."""
    if cfg.lora:  # before save_policy merges them
        model.save_pretrained(str(out / "adapters"))
    task = None if cfg.goals == "base" else task  # the base policy is pretrained for both tasks
    save_policy(model, out / "policy", meta={"task": task, "train": asdict(cfg), "steps": cfg.steps})
    (out / "curve.json").write_text(json.dumps(curve) + "\n")
    plot_learning_curve(curve, out / "curve.png")


def _val_batcher(policy, val: Dataset, use_cctv: bool, goals: str, progress: bool) -> FrameBatcher:
    """Batches of a validation split, from the cached stem features when the policy's stem is frozen."""
    stems = None
    if policy.cfg.freeze_vision_stem:
        stems = [encode_dataset(policy, val, "val", use_cctv, progress=progress)]
    return FrameBatcher(ConcatFrames([val]), use_cctv, goals, stems)


def validation_loss(checkpoint: str | Path, data: str | Path, progress: bool = True) -> dict:
    """A checkpoint's waypoint loss on *every* validation frame of a dataset.

    Training validates on ``val_frames`` frames drawn with its own seed, so its curves compare steps of
    one run; runs of different seeds or recipes are compared here, on the same frames."""
    model, meta = load_policy(checkpoint)
    val = Dataset(data, split="val")
    if len(val) == 0:
        raise ValueError(f"{data}: the validation split has no frames")
    goals = (meta.get("train") or {}).get("goals", "scenario")
    batcher = _val_batcher(model, val, model.cfg.use_cctv, goals, progress)
    return {
        "checkpoint": str(checkpoint),
        "data": str(data),
        "val_frames": len(val),
        **_validate(model, batcher, np.arange(len(val)), 0.0),
    }


@torch.no_grad()
def _validate(model, batcher: FrameBatcher, idx, smooth_weight) -> dict:
    model.eval()
    losses, snips = [], []
    for i in range(0, len(idx), 30):
        x, target, snip = batcher(idx[i : i + 30])
        pred = model(*x)
        per = ((pred - target) ** 2).sum(-1).mean(-1)
        losses += per.tolist()
        snips += snip.tolist()
    losses, snips = np.array(losses), np.array(snips, bool)
    out = {"val_loss": round(float(losses.mean()), 5)}
    if snips.any():
        out["val_snippet_loss"] = round(float(losses[snips].mean()), 5)
        out["snippet_to_overall"] = round(float(losses[snips].mean() / max(losses.mean(), 1e-9)), 3)
    return out

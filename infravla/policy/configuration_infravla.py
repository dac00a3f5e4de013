"""Configuration of the base navigation policy and of InfraVLA (paper §III-B, Table VI switches)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Literal

from infravla.errors import ConfigError, check_types, require
from infravla.policy.vision import PATCH, VisionConfig

# Upper bounds that no CPU-scale policy comes near; they stop a typo (or a 400-digit number) before
# torch tries to allocate it.
_MAX = {
    "d_model": 8192,
    "n_layers": 256,
    "n_heads": 256,
    "horizon": 256,
    "text_dim": 8192,
    "onboard_size": 2048,
    "cctv_size": 2048,
    "n_cctv": 64,
    "cctv_tokens_per_view": 65536,
    "lora_rank": 8192,
    "lora_alpha": 65536,
}


@dataclass
class InfraVLAConfig:
    # backbone (the miniature stand-in for OmniVLA's LLaMA)
    d_model: int = 128
    """Width of the backbone's tokens (channels; n_heads must divide it)."""
    n_layers: int = 4
    """Number of transformer blocks in the backbone."""
    n_heads: int = 4
    """Attention heads per transformer block."""
    mlp_ratio: float = 2.0
    """Hidden width of each block's MLP, as a multiple of d_model."""
    horizon: int = 8
    """Waypoints H the policy predicts (steps), 4 values each: 4H action tokens."""
    vision: VisionConfig = field(default_factory=VisionConfig)
    """The vision encoder (same shape for the on-board and CCTV views)."""
    text_dim: int = 384
    """Size of the instruction embedding from the language encoder (MiniLM: 384)."""
    onboard_size: int = 64
    """Side of the square on-board camera image (px, a multiple of 8)."""
    cctv_size: int = 128
    """Side of each square ceiling (CCTV) camera image (px, a multiple of 8)."""
    # First attention layer initialised to attend by token similarity, so the instruction token
    # finds the CCTV tokens of the named object from step one (see infravla/train/binding.py).
    similarity_init: bool = True
    """Initialise the first attention layer to attend by token similarity (instruction finds its object)."""
    similarity_gain: float = 2.0
    """Scale of that similarity initialisation (attention scores ~ gain^2 x token inner product)."""
    # Action tokens start as the instruction's token (plus position) rather than zeros, so that in
    # the first layer each of them queries the CCTV tokens for the named object itself; the binding
    # probe found a query token of learned content stuck at chance, an instructed one not.
    instructed_action_tokens: bool = True
    """Start the action tokens as the instruction's token (plus position) instead of zeros."""
    # InfraVLA's extension; use_cctv=False is the base model and the no-CCTV baseline
    use_cctv: bool = True
    """Feed the ceiling (CCTV) views to the policy (InfraVLA); off: the base model, no-CCTV baseline."""
    n_cctv: int = 4
    """Number of ceiling (CCTV) cameras the policy reads (with camera_embedding "pose": any number)."""
    # Not the paper's: its CCTV tokens know their view by position among four fixed cameras. With "pose"
    # each token carries an embedding of its camera's pose and field of view instead, so one policy takes
    # four views or eight, in any order, in any facility (issue 41).
    camera_embedding: Literal["index", "pose"] = "index"
    """How a CCTV token knows its camera: "index" (a learned embedding per view position) or "pose"."""
    # Not the paper's: its policy knows no pose of its own, so from a start it was never trained on it has
    # to place itself from the images alone. With this on, the goal token also carries the robot's pose in
    # the facility frame (the frame the ceiling cameras' poses are in), so it can go from anywhere (issue 36).
    robot_pose: bool = False
    """Add the robot's own pose (x, y, heading in the facility frame) to the goal-pose token."""
    cctv_tokens_per_view: int = 64
    """Tokens per CCTV view: 64 = 256 cells pooled 2x2 (paper); 16 = pooled 4x4 (Table VI)."""
    shared_cctv_encoder: bool = False
    """Use one vision encoder for both on-board and CCTV views (Table VI)."""
    cctv_first: bool = False
    """Put the CCTV tokens before the on-board tokens in the sequence (Table VI)."""
    # Not the default: a decoder's causal mask, as in the paper's LLaMA backbone, under which the token
    # order decides what each token can see. Our backbone attends both ways and its positions are
    # learned per modality, so without the mask ``cctv_first`` only permutes the sequence.
    causal: bool = False
    """Use a causal attention mask, as in the paper's decoder backbone (off: tokens attend both ways)."""
    # Not in the paper, off by default: the CCTV tokens are keys and values of every attention layer but
    # are not themselves updated (cross-attention, as in Flamingo-style readers). The backbone then
    # runs on the 98 tokens of the base model and each block reads the 256 CCTV tokens through its own
    # norm and key/value projections, so the step costs far less than the paper's 354-token sequence
    # (the latency target; docs/results.md). Same parameters, so it applies to any checkpoint.
    cctv_read_only: bool = False
    """Read CCTV tokens as keys/values only (cross-attention), not update them; faster (not in the paper)."""
    # Not in the paper, needs cctv_read_only: which of the sequence's tokens read the CCTV tokens. "all":
    # every one. "query": the goal, instruction and action tokens (34 of 98) but not the 64 on-board
    # tokens; "instruction": the goal and instruction tokens alone (2). The others learn what the cameras
    # show from the readers in the next block, as a Perceiver's latents read their input, and the cost
    # of a view grows with the readers, not the 98 tokens (the latency target of 16 views at 2x the
    # no-CCTV step, issue 41). No weights of its own: it applies to any read-only checkpoint.
    cctv_readers: Literal["all", "query", "instruction"] = "all"
    """With cctv_read_only: the tokens that attend to the CCTV tokens: "all", "query" (goal, instruction, action) or "instruction" (goal, instruction)."""
    # Not in the paper, off by default: the CCTV branch's own encoder as a patch embedding
    # (vision.stem "patch"), aligned in its own stage 0 (checkpoints/vision-patch), instead of a copy of
    # the on-board encoder. In closed loop only the few cells a moving robot touches are recomputed, in
    # three small products, so four views cost far less of a step (the latency target, issue 39).
    cctv_stem: Literal["conv", "patch"] = "conv"
    """The CCTV encoder's layers: "conv" (a copy of the on-board encoder, paper) or "patch" (its own patch stem)."""
    freeze_onboard_encoder: bool = False
    """Keep the on-board vision encoder frozen during training (Table VI)."""
    freeze_encoder_and_backbone: bool = False
    """Keep the on-board encoder and the backbone frozen (Table VI: "frozen on-board encoder and LLM")."""
    # Not in the paper: keep the convolutional stems of both encoders at their language-aligned
    # pretrained state (alignment head, projectors and backbone still adapt). On this 2-core CPU it
    # lets training encode every frame once; measured speed-up in docs/results.md.
    freeze_vision_stem: bool = False
    """Keep both encoders' convolutional stems at their pretrained state (faster; not in the paper)."""
    # Not in the paper: each CCTV token also carries how similar its cell is to the instruction in the
    # frozen aligned space of the miniature SigLIP (cosine, standardised over all CCTV tokens of the
    # sample), times a learned vector that the action tokens also carry. The comparison has no trained
    # word-specific part, so it holds for any word MiniLM places near the object's name; the policy's
    # own language projection fits the training names as points (docs/results.md, Synonyms).
    cctv_relevance: bool = False
    """Give each CCTV token its similarity to the instruction in the aligned space (not in the paper)."""
    # Not in the paper, off by default; needs cctv_relevance. False keeps the instruction embedding out
    # of the backbone (the language token carries none, the action tokens no instruction), so the
    # instruction reaches the policy only as each CCTV cell's relevance: the policy cannot fit the
    # training names as points, and an unseen word cannot reach the driving (docs/results.md, Synonyms).
    instruction_in_backbone: bool = True
    """Feed the instruction embedding into the backbone; off (needs cctv_relevance): only as CCTV relevance."""
    # Not in the paper: the instructions the policy was trained to follow (e.g. "move toward the box").
    # When given, at inference each instruction's MiniLM embedding is replaced by that of the nearest one
    # of these (cosine), so "could you go to the box?" reaches the backbone as the token the policy knows;
    # training keeps the embeddings it is given (a canonical instruction is its own nearest, so training
    # and the canonical evaluations are unchanged). Empty: the embedding goes in as it is (the paper).
    instruction_vocabulary: tuple[str, ...] = ()
    """Trained instructions; at inference each instruction is mapped to the nearest one (empty: off)."""
    # LoRA fine-tuning (paper: rank 16, alpha 8, all linear layers)
    lora_rank: int = 16
    """Rank of the LoRA adapters used in fine-tuning (paper: 16)."""
    lora_alpha: int = 8
    """LoRA scaling factor alpha (paper: 8)."""
    lora_dropout: float = 0.0
    """Dropout probability on the LoRA adapters' input, in [0, 1)."""

    def __post_init__(self):
        """Reject a config the policy cannot be built from, naming the field, when it is loaded (not on the
        first forward pass)."""
        check_types(self)
        for name, hi in _MAX.items():
            v = getattr(self, name)
            require(1 <= v <= hi, name, v, f"must be an integer in [1, {hi}]")
        require(
            self.d_model % self.n_heads == 0,
            "n_heads",
            self.n_heads,
            f"does not divide d_model = {self.d_model} (each head gets d_model / n_heads channels)",
        )
        for name in ("onboard_size", "cctv_size"):
            v = getattr(self, name)
            require(v % PATCH == 0, name, v, f"must be a multiple of {PATCH} px (the encoder's patch size)")
        require(0 < self.mlp_ratio <= 64, "mlp_ratio", self.mlp_ratio, "must lie in (0, 64]")
        require(
            self.cctv_readers == "all" or self.cctv_read_only,
            "cctv_readers",
            self.cctv_readers,
            "needs cctv_read_only (in the paper's layout every token attends to every other)",
        )
        require(
            self.cctv_stem == "conv" or not self.shared_cctv_encoder,
            "cctv_stem",
            self.cctv_stem,
            "needs a CCTV encoder of its own (shared_cctv_encoder is on)",
        )
        require(abs(self.similarity_gain) <= 1e3, "similarity_gain", self.similarity_gain, "must lie in [-1000, 1000]")
        require(0 <= self.lora_dropout < 1, "lora_dropout", self.lora_dropout, "must be a probability in [0, 1)")
        self.instruction_vocabulary = tuple(self.instruction_vocabulary)
        for i, t in enumerate(self.instruction_vocabulary):
            require(
                isinstance(t, str) and t.strip() != "", f"instruction_vocabulary[{i}]", t, "must be a non-empty string"
            )
        require(
            len(set(self.instruction_vocabulary)) == len(self.instruction_vocabulary),
            "instruction_vocabulary",
            list(self.instruction_vocabulary),
            "lists an instruction twice",
        )
        check_types(self.vision, "vision.")
        for name in ("width", "text_dim"):
            v = getattr(self.vision, name)
            require(1 <= v <= 8192, f"vision.{name}", v, "must be an integer in [1, 8192]")
        # the on-board encoder is the shipped stage 0's; a patch stem is for the CCTV branch (cctv_stem)
        require(self.vision.stem == "conv", "vision.stem", self.vision.stem, 'must be "conv" (set cctv_stem instead)')
        try:
            self.cctv_pool
        except ValueError as e:
            raise ConfigError(f"cctv_tokens_per_view: {e}") from None

    @property
    def n_action_tokens(self) -> int:
        return 4 * self.horizon

    @property
    def cctv_pool(self) -> int:
        cells = (self.cctv_size // 8) ** 2
        ratio = cells // self.cctv_tokens_per_view
        side = int(round(ratio**0.5))
        if side * side != ratio or cells % self.cctv_tokens_per_view:
            raise ValueError(
                f"cctv_tokens_per_view={self.cctv_tokens_per_view} does not divide the {cells} cells of a "
                f"{self.cctv_size} px view into square pools"
            )
        return side

    def to_dict(self) -> dict:
        d = asdict(self)
        d["vision"] = self.vision.to_dict()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> InfraVLAConfig:
        """Build from a JSON object; a ConfigError names the first bad field."""
        if not isinstance(d, dict):
            raise ConfigError(f"must be an object of InfraVLAConfig fields, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(map(str, set(d) - known))
        if unknown:
            raise ConfigError(f"unknown InfraVLAConfig fields: {unknown}")
        d = dict(d)
        if "vision" in d:
            v = d["vision"]
            if isinstance(v, dict):
                extra = sorted(map(str, set(v) - {f.name for f in fields(VisionConfig)}))
                if extra:
                    raise ConfigError(
                        f"vision.{extra[0]}: unknown field (allowed: {', '.join(f.name for f in fields(VisionConfig))})"
                    )
                d["vision"] = VisionConfig(**v)
            elif not isinstance(v, VisionConfig):
                raise ConfigError(f"vision: must be an object with width and text_dim, got {type(v).__name__}")
        return cls(**d)

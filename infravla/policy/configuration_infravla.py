"""Configuration of the base navigation policy and of InfraVLA (paper §III-B, Table VI switches)."""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields

from infravla.policy.vision import VisionConfig


@dataclass
class InfraVLAConfig:
    # backbone (the miniature stand-in for OmniVLA's LLaMA)
    d_model: int = 128
    n_layers: int = 4
    n_heads: int = 4
    mlp_ratio: float = 2.0
    horizon: int = 8  # H waypoints, 4 values each -> 4H action tokens
    vision: VisionConfig = field(default_factory=VisionConfig)
    text_dim: int = 384
    onboard_size: int = 64
    cctv_size: int = 128
    # First attention layer initialised to attend by token similarity, so the instruction token
    # finds the CCTV tokens of the named object from step one (see infravla/train/binding.py).
    similarity_init: bool = True
    similarity_gain: float = 2.0
    # Action tokens start as the instruction's token (plus position) rather than zeros, so that in
    # the first layer each of them queries the CCTV tokens for the named object itself; the binding
    # probe found a query token of learned content stuck at chance, an instructed one not.
    instructed_action_tokens: bool = True
    # InfraVLA's extension; use_cctv=False is the base model and the no-CCTV baseline
    use_cctv: bool = True
    n_cctv: int = 4
    cctv_tokens_per_view: int = 64  # 256 cells pooled 2x2 (paper); 16 = pooled 4x4 (Table VI)
    shared_cctv_encoder: bool = False  # Table VI: one encoder for on-board and CCTV views
    cctv_first: bool = False  # Table VI: CCTV tokens before the on-board tokens
    # Not the default: a decoder's causal mask, as in the paper's LLaMA backbone, under which the token
    # order decides what each token can see. Our backbone attends both ways and its positions are
    # learned per modality, so without the mask ``cctv_first`` only permutes the sequence.
    causal: bool = False
    # Not in the paper, off by default: the CCTV tokens are keys and values of every attention layer but
    # are not themselves updated (cross-attention, as in Flamingo-style readers). The backbone then
    # runs on the 98 tokens of the base model and each block reads the 256 CCTV tokens through its own
    # norm and key/value projections, so the step costs far less than the paper's 354-token sequence
    # (the latency target; docs/results.md). Same parameters, so it applies to any checkpoint.
    cctv_read_only: bool = False
    freeze_onboard_encoder: bool = False  # Table VI
    freeze_encoder_and_backbone: bool = False  # Table VI ("frozen on-board encoder and LLM")
    # Not in the paper: keep the convolutional stems of both encoders at their language-aligned
    # pretrained state (alignment head, projectors and backbone still adapt). On this 2-core CPU it
    # lets training encode every frame once; measured speed-up in docs/results.md.
    freeze_vision_stem: bool = False
    # Not in the paper: each CCTV token also carries how similar its cell is to the instruction in the
    # frozen aligned space of the miniature SigLIP (cosine, standardised over all CCTV tokens of the
    # sample), times a learned vector that the action tokens also carry. The comparison has no trained
    # word-specific part, so it holds for any word MiniLM places near the object's name; the policy's
    # own language projection fits the training names as points (docs/results.md, Synonyms).
    cctv_relevance: bool = False
    # Not in the paper, off by default; needs cctv_relevance. False keeps the instruction embedding out
    # of the backbone (the language token carries none, the action tokens no instruction), so the
    # instruction reaches the policy only as each CCTV cell's relevance: the policy cannot fit the
    # training names as points, and an unseen word cannot reach the driving (docs/results.md, Synonyms).
    instruction_in_backbone: bool = True
    # LoRA fine-tuning (paper: rank 16, alpha 8, all linear layers)
    lora_rank: int = 16
    lora_alpha: int = 8
    lora_dropout: float = 0.0

    @property
    def n_action_tokens(self) -> int:
        return 4 * self.horizon

    @property
    def cctv_pool(self) -> int:
        cells = (self.cctv_size // 8) ** 2
        ratio = cells // self.cctv_tokens_per_view
        side = int(round(ratio**0.5))
        if side * side != ratio or cells % self.cctv_tokens_per_view:
            raise ValueError(f"cctv_tokens_per_view={self.cctv_tokens_per_view} does not divide the {cells} cells of a "
                             f"{self.cctv_size} px view into square pools")
        return side

    def to_dict(self) -> dict:
        d = asdict(self)
        d["vision"] = self.vision.to_dict()
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "InfraVLAConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown InfraVLAConfig fields: {unknown}")
        d = dict(d)
        if "vision" in d and isinstance(d["vision"], dict):
            d["vision"] = VisionConfig(**d["vision"])
        return cls(**d)

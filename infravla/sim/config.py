"""Rendering configuration of the simulated warehouse."""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class SimConfig:
    """Image sizes and fields of view.

    Defaults (see README, "Cameras"): 128 px ceiling views at 50° so that the smallest object in the
    farthest placement still covers well over 4x4 px in the view that sees it; a 64 px on-board
    view at 90°, cheap to render and enough to see the aisle ahead.
    """

    cctv_size: int = 128
    cctv_fov_deg: float = 50.0
    cctv_aim_fraction: float = 0.4  # where along its aisle a corner camera looks (0 near, 1 far)
    onboard_size: int = 64
    onboard_fov_deg: float = 90.0
    onboard_far_m: float = 10.0  # the paper places blockers where the on-board camera does not see them early

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SimConfig":
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown SimConfig fields: {sorted(unknown)}")
        return cls(**d)

"""Rendering configuration of the simulated warehouse."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from infravla.errors import ConfigError, check_types, require

MAX_IMAGE_SIZE = 2048  # px; the renderer holds a few images of this size per camera


# Fields of earlier versions, now the facility's (each camera's pose and field of view lives in
# infravla/facilities/*.json): a dataset's metadata that still holds them loads when they hold the paper
# facility's values, which every dataset written with them did.
_LEGACY = {"cctv_fov_deg": 50.0, "cctv_aim_fraction": 0.4}


@dataclass(frozen=True)
class SimConfig:
    """Image sizes of what the simulator renders; where the ceiling cameras hang, where they look and
    their fields of view are the facility's (``infravla.floorplan``).

    Defaults (see README, "Cameras"): 128 px ceiling views, so that in the paper's facility (cameras at
    50°) the smallest object in the farthest placement still covers well over 4x4 px in the view that
    sees it; a 64 px on-board view at 90°, cheap to render and enough to see the aisle ahead.
    """

    cctv_size: int = 128
    """Side of each square ceiling (CCTV) image as the policy reads it (px); every camera is rendered at it."""
    onboard_size: int = 64
    """Side of the square on-board camera image (px)."""
    onboard_fov_deg: float = 90.0
    """Field of view of the on-board camera (deg)."""
    # the paper places blockers where the on-board camera does not see them early
    onboard_far_m: float = 10.0
    """How far the on-board camera sees (m, far clipping plane); blockers beyond it are not seen early."""

    def __post_init__(self):
        """Reject a setting the renderer cannot use (a negative size aborts pybullet) before anything runs."""
        check_types(self, "sim.")
        for name in ("cctv_size", "onboard_size"):
            v = getattr(self, name)
            require(1 <= v <= MAX_IMAGE_SIZE, f"sim.{name}", v, f"must be an image size in [1, {MAX_IMAGE_SIZE}] px")
        require(
            0 < self.onboard_fov_deg < 180, "sim.onboard_fov_deg", self.onboard_fov_deg,
            "must be a field of view in (0, 180) degrees",
        )  # fmt: skip
        require(
            self.onboard_far_m > 0.05, "sim.onboard_far_m", self.onboard_far_m, "must be beyond the near plane (0.05 m)"
        )

    @classmethod
    def for_policy(cls, policy_cfg) -> SimConfig:
        """The settings that render what a policy reads: its ceiling and on-board image sizes (any object
        with ``cctv_size`` and ``onboard_size``, e.g. an ``InfraVLAConfig``), the other settings default."""
        return cls(cctv_size=policy_cfg.cctv_size, onboard_size=policy_cfg.onboard_size)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> SimConfig:
        if not isinstance(d, dict):
            raise ConfigError(f"sim: must be an object of SimConfig fields, got {type(d).__name__}")
        d = dict(d)
        for key, paper in _LEGACY.items():
            if key in d:
                v = d.pop(key)
                if v != paper:
                    raise ConfigError(
                        f"sim.{key}: {v!r} is not supported: ceiling cameras are the facility's now "
                        "(infravla/facilities/*.json, docs/facility.md)"
                    )
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown SimConfig fields: {sorted(map(str, unknown))}")
        return cls(**d)

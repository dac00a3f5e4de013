"""Policies built from other policies (pure protocol: no simulator, no torch)."""

from __future__ import annotations

import dataclasses

from infravla.policy.protocol import Observation, PolicyError


class CameraSelection:
    """``policy`` shown only the ceiling cameras ``names``, in that order, of whatever facility it drives
    in: a policy trained on the paper's four corner cameras runs in a hall with more (``infravla eval
    --cameras NW NE SW SE``), or a camera is left out to see what the policy does without it."""

    def __init__(self, policy, names):
        self.policy = policy
        self.names = tuple(names)
        if not self.names or len(set(self.names)) != len(self.names):
            raise PolicyError(f"--cameras: {list(self.names)} must name distinct cameras")
        self.spec = dataclasses.replace(policy.spec, cameras=len(self.names))

    def reset(self, scenario=None) -> None:
        self.policy.reset(scenario)

    def select(self, obs: Observation) -> Observation:
        by_name = {v.name: v for v in obs.cctv}
        missing = [n for n in self.names if n not in by_name]
        if missing:
            raise PolicyError(f"--cameras: {', '.join(missing)} not among the facility's ({', '.join(by_name)})")
        return dataclasses.replace(obs, cctv=tuple(by_name[n] for n in self.names))

    def act(self, obs: Observation):
        return self.policy.act(self.select(obs))


def cameras_to_show(spec, camera_names, chosen=None) -> tuple[str, ...] | None:
    """Which of a facility's ``camera_names`` a policy of ``spec`` is shown: None when it takes them all
    (it reads no ceiling views, takes any number, or exactly as many as there are), else ``chosen`` or
    the first ``spec.cameras`` of them (in the bundled facilities: the four corner cameras, as in the
    paper's hall). PolicyError when the facility has fewer cameras than the policy reads, or ``chosen``
    is not ``spec.cameras`` of its cameras."""
    names = tuple(camera_names)
    if not spec.reads_cctv or spec.cameras is None or (spec.cameras == len(names) and chosen is None):
        return None
    if len(names) < spec.cameras:
        raise PolicyError(
            f"the policy reads {spec.cameras} ceiling views; this facility has {len(names)} cameras ({', '.join(names)})"
        )
    pick = tuple(chosen) if chosen is not None else names[: spec.cameras]
    missing = [n for n in pick if n not in names]
    if missing or len(pick) != spec.cameras or len(set(pick)) != len(pick):
        raise PolicyError(
            f"cameras {list(pick)}: the policy reads {spec.cameras} distinct ceiling views, of {', '.join(names)}"
        )
    return pick

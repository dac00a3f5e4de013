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

"""Where the policy step goes with 16 ceiling views (read-only CCTV tokens): cProfile over a real
rollout's observations in the paper's hall with cameras added on its long walls, as `infravla bench views`
builds it. Prints the calls by cumulative time; the shares, not the times, are what to read.

    python scripts/profile_views.py        # about a minute
"""

from __future__ import annotations

import cProfile
import pstats
import tempfile

import torch

from infravla.bench import paper_hall_with_cameras, rollout_observations
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.inputs import PolicyRunner
from infravla.policy.modeling_infravla import InfraVLAPolicy
from infravla.sim.env import WarehouseEnv
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario


def main(views: int = 16, steps: int = 40) -> None:
    torch.manual_seed(0)
    base = gen.testset("semantic", "test")[0]
    with tempfile.TemporaryDirectory() as tmp:
        sc = Scenario.from_dict({**base.to_dict(), "facility": paper_hall_with_cameras(views, tmp)})
        env = WarehouseEnv("semantic")
        stream = rollout_observations(env, steps, scenario=sc)
        env.close()
    runner = PolicyRunner(InfraVLAPolicy(InfraVLAConfig(n_cctv=views, cctv_read_only=True)).eval())
    for obs in stream[:3]:  # warm-up: the first step encodes every view in full
        runner(obs)
    prof = cProfile.Profile()
    prof.enable()
    for obs in stream[3:]:
        runner(obs)
    prof.disable()
    pstats.Stats(prof).sort_stats("cumulative").print_stats(28)


if __name__ == "__main__":
    main()

"""Where the closed-loop policy step's time goes, without CCTV and with read-only CCTV tokens: the
parts behind `infravla bench policy`'s latency ratio (docs/results.md, Read-only CCTV tokens). Fresh
default-size policies along a real rollout, the two interleaved step by step so both see the same load.

    python scripts/latency_breakdown.py [--steps 60] [--passes 3]
"""

import argparse
import statistics
import time

import numpy as np
import torch

from infravla.bench import rollout_observations
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.inputs import PolicyRunner, policy_inputs, to_tensors
from infravla.policy.modeling_infravla import InfraVLAPolicy, _assemble
from infravla.sim.env import WarehouseEnv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--passes", type=int, default=3)
    a = ap.parse_args()
    torch.manual_seed(0)
    env = WarehouseEnv("semantic")
    stream = rollout_observations(env, a.steps)
    env.close()
    plain = InfraVLAPolicy(InfraVLAConfig(use_cctv=False)).eval()
    ro = InfraVLAPolicy(InfraVLAConfig(cctv_read_only=True)).eval()
    t: dict[str, list] = {}
    with torch.no_grad():
        for _ in range(a.passes):
            runner = PolicyRunner(ro)  # its stem and token cache, fresh each pass like a new rollout
            for i, obs in enumerate(stream):
                keep = i >= 3  # the first steps encode every view in full
                t0 = time.perf_counter()
                x = to_tensors(*policy_inputs(obs, use_cctv=False))[:3]
                t1 = time.perf_counter()
                parts = plain.token_parts(*x)
                t2 = time.perf_counter()
                plain._blocks(*_assemble(parts))
                t3 = time.perf_counter()
                x = to_tensors(*policy_inputs(obs, use_cctv=False))[:3]
                t4 = time.perf_counter()
                cctv = runner._cctv(np.asarray(obs["cctv"]))
                t5 = time.perf_counter()
                parts = ro.token_parts(*x, cctv, runner._tokens)
                c = parts.pop("cctv")
                t6 = time.perf_counter()
                context = ro._read_only_context(c, runner._tokens)
                t7 = time.perf_counter()
                ro._blocks(*_assemble(parts), context)
                t8 = time.perf_counter()
                if keep:
                    for key, dt in (
                        ("no CCTV: inputs", t1 - t0),
                        ("no CCTV: tokens (on-board encoder)", t2 - t1),
                        ("no CCTV: backbone (98 tokens)", t3 - t2),
                        ("no CCTV: step", t3 - t0),
                        ("read-only: inputs", t4 - t3),
                        ("read-only: CCTV stem + pooling", t5 - t4),
                        ("read-only: tokens (on-board + changed CCTV cells)", t6 - t5),
                        ("read-only: CCTV keys/values (changed cells)", t7 - t6),
                        ("read-only: backbone (98 tokens + 256 keys)", t8 - t7),
                        ("read-only: step", t8 - t3),
                    ):
                        t.setdefault(key, []).append(dt)
    for key, v in t.items():
        print(f"{key:52s} {1000 * statistics.median(v):7.3f} ms")
    print(
        f"ratio (medians of the steps): {statistics.median(t['read-only: step']) / statistics.median(t['no CCTV: step']):.2f}"
    )


if __name__ == "__main__":
    main()

"""How often the pixel attribution and the token attribution name the same ceiling view (issue 39).

For each checkpoint, on the snippet frames of the task's probe set that ``infravla probe --pixel-frames``
uses: attribution over the ceiling pixels (integrated gradients from black views, or occlusion of one
16 px patch at a time), pooled per view, and integrated gradients over the InfraVLA tokens, and whether
the view with the largest share is the same. Writes one JSON file (per checkpoint: the frames, the
agreement, each frame's two top views) and prints a table.

    python scripts/attribution_agreement.py --frames 8 --out docs/results/attribution_agreement.json \\
        semantic-stage1 semantic-stage2 spatial-stage1 spatial-stage2
"""

import argparse
import sys
import time

from infravla.data.store import Dataset
from infravla.files import atomic_write_json
from infravla.policy import registry
from infravla.probes.run import pixel_summary, probe_set
from infravla.sim.config import SimConfig


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--frames", type=int, default=8, help="snippet frames per checkpoint")
    ap.add_argument("--out", required=True, help="the JSON file to write")
    ap.add_argument(
        "--method",
        choices=("integrated_gradients", "occlusion"),
        default="integrated_gradients",
        help="over the pixels",
    )
    a = ap.parse_args(argv)
    rows = {}
    for name in a.checkpoints:
        d = registry.load(name)
        t0 = time.perf_counter()
        ds = Dataset(probe_set(d.task, SimConfig.for_policy(d.policy.spec), progress=False))
        px = pixel_summary(d, ds, a.frames, True, a.method)
        rows[name] = {
            "task": d.task,
            "frames": px["frames"],
            "top_view_agreement": px["top_view_agreement"],
            "pixel_view_shares": px["view_shares"],
            "per_frame": [
                {"frame": f["frame"], "pixel_top_view": f["top_view"], "token_top_view": f["token_top_view"]}
                for f in px["per_frame"]
            ],
            "seconds": round(time.perf_counter() - t0, 1),
        }
        print(f"{name:24s} {d.task:9s} agreement {px['top_view_agreement']:.2f} over {px['frames']} frames", flush=True)
    doc = {
        "about": __doc__.split("\n\n")[0],
        "method": a.method,
        "command": "python " + " ".join(sys.argv),
        "checkpoints": rows,
    }
    atomic_write_json(a.out, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())

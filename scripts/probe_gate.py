"""Run ``infravla probe`` on every checkpoint of a verdicts file and fail when a verdict differs from
the expected one: the CI gate that catches a retrained checkpoint turning into a copycat (issue 36).
Copy it, with your own verdicts file, into your CI.

    python scripts/probe_gate.py .ci/expected_verdicts.json [--only NAME ...] [--jobs N]

The file: {"checkpoints": {NAME_OR_DIR: {"task": "semantic|spatial", "exit": 0|1}}}, and optionally
"facility" (the probe set's hall, default paper) in an entry; exit 0 means the policy uses its cameras,
1 a shortcut (or no CCTV input). Exit 0 when every verdict matches, 1 if one
does not, 2 if a probe could not run (bad input).
"""

import argparse
import concurrent.futures
import json
import os
import subprocess
import sys
import time
from pathlib import Path

VERDICT = {0: "uses cameras", 1: "shortcut / no CCTV"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("verdicts", help="JSON file of expected verdicts")
    p.add_argument("--only", nargs="*", help="check only these checkpoints")
    p.add_argument("--jobs", type=int, default=2, help="probes run at once, each with one torch thread (default 2)")
    a = p.parse_args(argv)
    expected = json.loads(Path(a.verdicts).read_text())["checkpoints"]
    names = a.only or list(expected)
    unknown = [n for n in names if n not in expected]
    if unknown:
        print(f"probe_gate: not in {a.verdicts}: {', '.join(unknown)}", file=sys.stderr)
        return 2
    wrong, broken = [], []

    def probe(name: str):
        want = expected[name]
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "infravla.cli", "probe", "--checkpoint", name, "--task", want["task"]]
            + (["--facility", want["facility"]] if "facility" in want else []),
            capture_output=True,
            text=True,
            # one torch thread per probe when several run at once: the same figures (checked on
            # semantic-stage2), and two one-thread probes use the two cores better than one two-thread one
            env={**os.environ, "OMP_NUM_THREADS": "1"} if a.jobs > 1 else None,
        )
        return r, time.perf_counter() - t0

    with concurrent.futures.ThreadPoolExecutor(max(1, a.jobs)) as pool:
        for name, (r, took) in zip(names, pool.map(probe, names)):  # reported in the file's order
            want = expected[name]
            got = VERDICT.get(r.returncode, f"error (exit {r.returncode})")
            ok = r.returncode == want["exit"]
            print(
                f"{'ok  ' if ok else 'FAIL'} {name:28s} {got:20s} expected {VERDICT[want['exit']]:20s} {took:5.0f} s",
                flush=True,
            )
            if r.returncode not in VERDICT:
                broken.append(name)
                print(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "(no message)", file=sys.stderr)
            elif not ok:
                wrong.append(name)
    if broken:
        return 2
    if wrong:
        print(f"probe_gate: verdict changed for {', '.join(wrong)}", file=sys.stderr)
        return 1
    print(f"probe_gate: {len(names)} checkpoints, every verdict as expected")
    return 0


if __name__ == "__main__":
    sys.exit(main())

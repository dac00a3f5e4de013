"""Outcomes of an evaluation on the ``anystart`` split by the kind of start: beside a wall, beside a shelf
end or anywhere free, and facing away from the goal or in any heading (the split's two axes,
``generators.anystart_scenarios``), each as successes, collisions and rollouts; plus how many collisions
came within 8 steps of the start.

    python scripts/anystart_breakdown.py evals/RUN-anystart.json   # written by infravla eval --split anystart
"""

import argparse
import json
import re
import sys

from infravla.tasks.generators import START_KINDS, anystart_start

NAME = re.compile(r"anystart-(\d{3})")
GROUPS = (*START_KINDS, "facing away", "any heading", "all")
EARLY_STEPS = 8


def breakdown(records: list[dict]) -> tuple[dict[str, list[int]], int]:
    """{group: [successes, collisions, rollouts]} and the number of collisions within EARLY_STEPS steps,
    each scenario grouped by the start ``anystart_start`` gave it (its index is in its name)."""
    rows = {g: [0, 0, 0] for g in GROUPS}
    early = 0
    for r in records:
        m = NAME.search(r["scenario"])
        if m is None:
            raise ValueError(f"{r['scenario']} is not an anystart scenario")
        kind, away = anystart_start(int(m.group(1)))
        for g in (kind, "facing away" if away else "any heading", "all"):
            rows[g][0] += bool(r["success"])
            rows[g][1] += bool(r["collision"])
            rows[g][2] += 1
        early += bool(r["collision"]) and r["steps"] <= EARLY_STEPS
    return rows, early


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval", help="the JSON file of infravla eval --split anystart")
    args = ap.parse_args()
    try:
        rows, early = breakdown(json.load(open(args.eval))["records"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"error: {args.eval}: not an anystart evaluation with records ({e})", file=sys.stderr)
        return 2
    print(f"{'start':12s} {'success':>8s} {'collision':>10s} {'rollouts':>9s}")
    for g in GROUPS:
        s, c, n = rows[g]
        print(f"{g:12s} {s:8d} {c:10d} {n:9d}")
    print(f"collisions within {EARLY_STEPS} steps of the start: {early}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

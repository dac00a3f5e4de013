"""Mean and sample standard deviation over training seeds of the eval summaries kept in a results JSON
file (docs/results/*.json, one key per run), so the "mean ± std over three seeds" figures in
docs/results.md come from one command rather than hand arithmetic.

    python scripts/seed_summary.py docs/results/spatial_dart.json scenes528_10k_stage2_seed0 \
        scenes528_10k_stage2_seed1 scenes528_10k_stage2_seed2
"""

import argparse
import json
import statistics
import sys
from decimal import ROUND_HALF_UP, Decimal

# metric: (scale, decimal places, unit) for printing; shares as percentages, clearance in metres
METRICS = {"sr": (100, 1, " %"), "route_share": (100, 1, " %"), "clearance_m": (1, 2, " m")}


def fmt(value: float, scale: int, places: int) -> str:
    """``value * scale`` rounded half up, as the docs write figures: a route share of 117/144 = 0.8125 is
    81.3 %, where float formatting (round half to even) gives 81.2. Scaled in decimal from the stored
    figure so that the float product cannot move it across the half."""
    return str((Decimal(repr(value)) * scale).quantize(Decimal(1).scaleb(-places), rounding=ROUND_HALF_UP))


def summarize(results: dict, keys: list[str]) -> dict:
    missing = [k for k in keys if k not in results]
    if missing:
        raise KeyError(f"not in the results file: {', '.join(missing)}")
    out = {"runs": len(keys)}
    for m in METRICS:
        values = [results[k][m] for k in keys if m in results[k]]
        if not values:
            continue
        if len(values) != len(keys):
            raise ValueError(f"{m} is in only {len(values)} of the {len(keys)} runs")
        out[m] = {
            "values": values,
            "mean": statistics.mean(values),
            "std": statistics.stdev(values) if len(values) > 1 else 0.0,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a results JSON file, e.g. docs/results/spatial_dart.json")
    ap.add_argument("keys", nargs="+", help="one key per training seed")
    a = ap.parse_args()
    with open(a.results) as f:
        results = json.load(f)
    try:
        s = summarize(results, a.keys)
    except (KeyError, ValueError) as e:
        sys.exit(f"seed_summary: {e.args[0]}")
    print(f"{s['runs']} runs (mean ± sample std)")
    for m, (k, places, unit) in METRICS.items():
        if m in s:
            vals = " / ".join(fmt(v, k, places) for v in s[m]["values"])
            print(f"  {m}: {fmt(s[m]['mean'], k, places)} ± {fmt(s[m]['std'], k, places)}{unit} ({vals})")


if __name__ == "__main__":
    main()

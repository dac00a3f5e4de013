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

METRICS = ("sr", "route_share", "clearance_m")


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
        out[m] = {"values": values, "mean": statistics.mean(values),
                  "std": statistics.stdev(values) if len(values) > 1 else 0.0}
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
    scale = {"sr": 100, "route_share": 100, "clearance_m": 1}
    unit = {"sr": " %", "route_share": " %", "clearance_m": " m"}
    print(f"{s['runs']} runs (mean ± sample std)")
    for m in METRICS:
        if m in s:
            k, u = scale[m], unit[m]
            vals = " / ".join(f"{v * k:.1f}" if k == 100 else f"{v:.2f}" for v in s[m]["values"])
            fmt = ".1f" if k == 100 else ".2f"
            print(f"  {m}: {s[m]['mean'] * k:{fmt}} ± {s[m]['std'] * k:{fmt}}{u} ({vals})")


if __name__ == "__main__":
    main()

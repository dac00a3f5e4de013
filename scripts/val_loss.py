"""Validation loss of checkpoints on every validation frame of one dataset, so that runs of different
seeds or recipes are compared on the same frames (a training curve validates on 240 frames drawn by its
own seed). docs/results.md (spatial, seed 2) uses it to show that a lower validation loss did not
fix a test failure.

    python scripts/val_loss.py --data data/spatial-dart CKPT [CKPT ...] [--json FILE]
"""

import argparse
import json

from infravla.train.finetune import validation_loss


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", help="shipped names or checkpoint folders")
    ap.add_argument("--data", required=True, help="the dataset whose validation split is scored")
    ap.add_argument("--json", help="also write the results to this file")
    a = ap.parse_args()
    rows = []
    for ckpt in a.checkpoints:
        r = validation_loss(ckpt, a.data)
        rows.append(r)
        print(
            f"{ckpt}: val_loss {r['val_loss']:.5f}, snippets {r.get('val_snippet_loss', float('nan')):.5f}"
            f" ({r['val_frames']} frames)",
            flush=True,
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()

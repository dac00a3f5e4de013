"""How far the frozen aligned space alone tells which ceiling view shows a named object, for the
training names and the synonym split's words: the ceiling the `cctv_relevance` switch can reach without
any word-specific training (docs/results.md, Synonyms). No training; 100 held-out probe scenes.

    python scripts/relevance_readout.py [--scenes 100] [--top 1 4]
"""

import argparse

from infravla import geometry as geo
from infravla.tasks import generators as gen
from infravla.train import binding


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--top", type=int, nargs="+", default=[1, 4], help="tokens per view averaged for its score")
    a = ap.parse_args()
    views, aisles = binding.render_scenes(a.scenes, 0, stream=43, progress=True)  # the probe's held-out scenes
    cells = binding.encode(*binding.load_vision(), views)
    sets = {"training names": [geo.OBJECT_NAMES[k] for k in geo.OBJECT_KINDS]}
    for s in (0, 1):
        sets[f"synonyms {s + 1}"] = [gen.SYNONYMS[k][s] for k in geo.OBJECT_KINDS]
    for top in a.top:
        print(f"view scored by its top {top} token(s) (chance 25 %):")
        for label, words in sets.items():
            per = binding.similarity_readout_per_word(cells, aisles, words, top)
            cols = ", ".join(f"{w} {100 * p:.0f} %" for w, p in zip(words, per))
            print(f"  {label:15s} mean {100 * sum(per) / 4:5.1f} %  ({cols})")


if __name__ == "__main__":
    main()

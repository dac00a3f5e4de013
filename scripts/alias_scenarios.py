"""Write the synonym split's 96 scenes with each instruction naming its object by a training alias
(infravla.train.aliases, cycled per object), for `infravla eval --scenarios DIR` (docs/results.md,
Synonyms): does a policy follow the words it was trained on, beyond the four names?

    python scripts/alias_scenarios.py --out data/alias-scenarios
"""

import argparse
import collections
import dataclasses
from pathlib import Path

from infravla.tasks import generators as gen
from infravla.train.aliases import TRAINING_ALIASES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    out = ap.parse_args().out
    out.mkdir(parents=True, exist_ok=True)
    by_kind = collections.defaultdict(list)
    for sc in gen.testset("semantic", "synonyms"):
        by_kind[sc.target].append(sc)
    n = 0
    for kind, scenarios in by_kind.items():
        words = TRAINING_ALIASES[kind]
        for j, sc in enumerate(scenarios):
            w = words[j % len(words)]
            name = sc.name.replace("semantic-syn-", "semantic-alias-") + "-" + w.replace(" ", "_")
            alias = dataclasses.replace(sc, instruction=f"move toward the {w}", name=name)
            (out / f"{name}.json").write_text(alias.to_json())
            n += 1
    print(f"{n} scenarios -> {out}")


if __name__ == "__main__":
    main()

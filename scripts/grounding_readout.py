"""How the instruction grounding was chosen (issue 36; docs/notebook/2026-12-18-generalisation.md):
readouts from the frozen MiniLM embedding to one of the four objects, compared on the training
vocabulary only (each training alias left out in turn: CV), then reported on the held-out phrasings and
word splits. ``canon`` (the nearest canonical instruction) is what ``instruction_vocabulary`` does.

    python scripts/grounding_readout.py     # about 1 min on 2 cores
"""

import re

import numpy as np

from infravla.geometry import OBJECT_NAMES
from infravla.policy import language
from infravla.tasks.generators import BLIND_SYNONYMS, SYNONYMS
from infravla.tasks.phrasings import BLIND_PHRASINGS, TEST_PHRASINGS, phrase
from infravla.train.aliases import TRAINING_ALIASES

KINDS = sorted(TRAINING_ALIASES)
E = language.embed
CV_TEMPLATES = (
    "move toward the {object}",
    "go to the {object}",
    "can you find the {object}?",
    "please head over to the {object} now",
)


def words_of(kind: str, drop: str | None = None) -> list[str]:
    """The object's name and training aliases, without the one left out."""
    return [w for w in (OBJECT_NAMES[kind],) + TRAINING_ALIASES[kind] if w != drop]


def alias_instructions(kind: str, drop: str | None) -> np.ndarray:
    return E([f"move toward the {w}" for w in words_of(kind, drop)])


def spans(text: str, n: int = 3) -> list[str]:
    t = re.findall(r"[a-z0-9'\-]+", text.lower())
    return [" ".join(t[i:j]) for i in range(len(t)) for j in range(i + 1, min(len(t), i + n) + 1)]


def scores(method: str, text: str, drop: str | None = None) -> list[float]:
    """One score per object kind; the readout picks the largest."""
    v = E(text)
    if method == "canon":  # nearest canonical instruction
        return list(E([f"move toward the {OBJECT_NAMES[k]}" for k in KINDS]) @ v)
    if method == "alias-mean":  # nearest mean of the object's alias instructions
        return [float(alias_instructions(k, drop).mean(0) @ v) for k in KINDS]
    if method == "centred":  # the same, with the template's common direction removed
        mu = np.concatenate([alias_instructions(k, drop) for k in KINDS]).mean(0)
        protos = [alias_instructions(k, drop).mean(0) - mu for k in KINDS]
        return [float(p @ (v - mu) / np.linalg.norm(p)) for p in protos]
    if method == "nearest-alias":  # the single nearest alias instruction
        return [float((alias_instructions(k, drop) @ v).max()) for k in KINDS]
    if method == "word-span":  # the best match of any 1-3 word span with a bare name or alias
        s = E(spans(text))
        return [float((s @ E(words_of(k, drop)).T).max()) for k in KINDS]
    raise ValueError(method)


def accuracy(method: str, items) -> float:
    return 100 * float(np.mean([int(np.argmax(scores(method, t, d))) == KINDS.index(k) for t, k, d in items]))


def main() -> None:
    cv = [(phrase(t, a), k, a) for k in KINDS for a in TRAINING_ALIASES[k] for t in CV_TEMPLATES]
    held = {
        "phrasings": [(phrase(t, OBJECT_NAMES[k]), k, None) for k in KINDS for t in TEST_PHRASINGS + BLIND_PHRASINGS],
        "synonyms": [(f"move toward the {w}", k, None) for k in KINDS for w in SYNONYMS[k]],
        "synonyms-blind": [(f"move toward the {w}", k, None) for k in KINDS for w in BLIND_SYNONYMS[k]],
    }
    for m in ("canon", "alias-mean", "centred", "nearest-alias", "word-span"):
        row = "  ".join(f"{name} {accuracy(m, items):5.1f} %" for name, items in held.items())
        print(f"{m:14s} CV on training aliases {accuracy(m, cv):5.1f} %  |  {row}")


if __name__ == "__main__":
    main()

"""How far the frozen MiniLM sentence embedding alone carries an instruction to its object (no policy):
for held-out phrasings and unseen object words, the share of instructions whose embedding is nearest the
canonical instruction of the right object ("move toward the <name>"), and the accuracy of a logistic
regression fitted on the training phrasings (with their typo variants) and names or aliases.

    python scripts/minilm_readout.py     # about 1 min on 2 cores
"""

import numpy as np
from sklearn.linear_model import LogisticRegression

from infravla.geometry import OBJECT_NAMES
from infravla.policy import language
from infravla.tasks.generators import BLIND_SYNONYMS, SYNONYMS
from infravla.tasks.phrasings import BLIND_PHRASINGS, TEST_PHRASINGS, phrase
from infravla.tasks.scenario import default_instruction
from infravla.train.aliases import TRAINING_ALIASES, TRAINING_PHRASINGS, typo

KINDS = sorted(TRAINING_ALIASES)


def bank(templates, words_of):
    """Embeddings of every template with every word of every object, and the object index of each."""
    x, y = [], []
    for ki, k in enumerate(KINDS):
        for w in words_of[k]:
            x.append(language.embed([phrase(t, w) for t in templates]))
            y += [ki] * len(templates)
    return np.concatenate(x), np.array(y)


def main() -> None:
    rng = np.random.default_rng(0)  # the typo variants PhrasingTable trains on
    train_templates = list(TRAINING_PHRASINGS) + [typo(t, rng) for t in TRAINING_PHRASINGS]
    names = {k: (OBJECT_NAMES[k],) for k in KINDS}
    canonical = language.embed([default_instruction(k) for k in KINDS])
    held_out = {
        "phrasing (names)": (TEST_PHRASINGS, names),
        "phrasing-blind (names)": (BLIND_PHRASINGS, names),
        "synonyms (move toward the ...)": (("move toward the {object}",), SYNONYMS),
        "synonyms-blind (move toward the ...)": (("move toward the {object}",), BLIND_SYNONYMS),
    }
    for fit_words, label in (
        (names, "names"),
        ({k: (OBJECT_NAMES[k],) + TRAINING_ALIASES[k] for k in KINDS}, "names + aliases"),
    ):
        x, y = bank(train_templates, fit_words)
        clf = LogisticRegression(C=10, max_iter=2000).fit(x, y)
        for split, (templates, words) in held_out.items():
            xt, yt = bank(templates, words)
            nearest = ((xt @ canonical.T).argmax(1) == yt).mean()
            print(
                f"{split:38s} nearest canonical {100 * nearest:5.1f} %   "
                f"logistic regression (fitted on {label}) {100 * (clf.predict(xt) == yt).mean():5.1f} %"
            )


if __name__ == "__main__":
    main()

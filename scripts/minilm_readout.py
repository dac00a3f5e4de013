"""How far the frozen MiniLM embedding alone carries an instruction to its object (no policy): for
held-out phrasings and unseen object words, the share of instructions that three readouts send to the
right object.

1. Sentence: the pooled embedding (what the policy's language token is) nearest the canonical
   instruction of the right object ("move toward the <name>"), and a logistic regression fitted on the
   training phrasings (with their typo variants) and names or aliases.
2. Word: the object word's own contextual token vectors (mean over its subword tokens) nearest those of
   the training names, or of the names and aliases, under three sentence templates.
3. Vision: the phrase "a <word>" nearest each object's prototype in the aligned space, the shipped stage
   0 encoder's mean cell feature of that object over 30 rendered scenes (what the relevance channel and
   the binding read).

    python scripts/minilm_readout.py     # about 2 min on 2 cores
"""

import functools

import numpy as np
import torch
from sklearn.linear_model import LogisticRegression
from torch.nn import functional as F

from infravla.geometry import OBJECT_NAMES
from infravla.policy import language
from infravla.tasks.generators import BLIND_SYNONYMS, SYNONYMS
from infravla.tasks.phrasings import BLIND_PHRASINGS, TEST_PHRASINGS, phrase
from infravla.tasks.scenario import default_instruction
from infravla.train.aliases import TRAINING_ALIASES, TRAINING_PHRASINGS, typo

KINDS = sorted(TRAINING_ALIASES)
NAMES = {k: (OBJECT_NAMES[k],) for k in KINDS}
ALIASES = {k: (OBJECT_NAMES[k],) + TRAINING_ALIASES[k] for k in KINDS}
UNSEEN = {"synonyms": SYNONYMS, "synonyms-blind": BLIND_SYNONYMS}


def bank(templates, words_of):
    """Embeddings of every template with every word of every object, and the object index of each."""
    x, y = [], []
    for ki, k in enumerate(KINDS):
        for w in words_of[k]:
            x.append(language.embed([phrase(t, w) for t in templates]))
            y += [ki] * len(templates)
    return np.concatenate(x), np.array(y)


def labelled(words_of):
    """(word, object index) for every word of every object."""
    return [(w, ki) for ki, k in enumerate(KINDS) for w in words_of[k]]


def sentence_readouts() -> None:
    rng = np.random.default_rng(0)  # the typo variants PhrasingTable trains on
    train_templates = list(TRAINING_PHRASINGS) + [typo(t, rng) for t in TRAINING_PHRASINGS]
    canonical = language.embed([default_instruction(k) for k in KINDS])
    held_out = {
        "phrasing (names)": (TEST_PHRASINGS, NAMES),
        "phrasing-blind (names)": (BLIND_PHRASINGS, NAMES),
        "synonyms (move toward the ...)": (("move toward the {object}",), SYNONYMS),
        "synonyms-blind (move toward the ...)": (("move toward the {object}",), BLIND_SYNONYMS),
    }
    for fit_words, label in ((NAMES, "names"), (ALIASES, "names + aliases")):
        x, y = bank(train_templates, fit_words)
        clf = LogisticRegression(C=10, max_iter=2000).fit(x, y)
        for split, (templates, words) in held_out.items():
            xt, yt = bank(templates, words)
            nearest = ((xt @ canonical.T).argmax(1) == yt).mean()
            print(
                f"sentence  {split:38s} nearest canonical {100 * nearest:5.1f} %   "
                f"logistic regression (fitted on {label}) {100 * (clf.predict(xt) == yt).mean():5.1f} %"
            )


@functools.cache  # each unseen word's vector serves both reference banks
def word_vector(sentence: str, word: str) -> np.ndarray:
    """The unit mean of ``word``'s contextual token vectors in ``sentence`` (MiniLM's last layer)."""
    model = language._load()
    tokens = model.encode([sentence], output_value="token_embeddings", convert_to_numpy=False)[0]
    ids = model.tokenizer(sentence)["input_ids"]
    wids = model.tokenizer(word, add_special_tokens=False)["input_ids"]
    at = next(i for i in range(len(ids)) if ids[i : i + len(wids)] == wids)
    v = tokens[at : at + len(wids)].mean(0)
    return (v / v.norm()).numpy()


def word_readouts() -> None:
    for template in ("move toward the {}", "{}", "a {} in a warehouse"):
        for fit_words, label in ((NAMES, "names"), (ALIASES, "names + aliases")):
            ref = labelled(fit_words)
            bx = np.stack([word_vector(template.format(w), w) for w, _ in ref])
            by = np.array([k for _, k in ref])
            row = []
            for split, words in UNSEEN.items():
                test = labelled(words)
                xt = np.stack([word_vector(template.format(w), w) for w, _ in test])
                hit = (by[(xt @ bx.T).argmax(1)] == np.array([k for _, k in test])).mean()
                row.append(f"{split} {100 * hit:5.1f} %")
            print(f"word      {template!r:22s} nearest {label:16s} " + "   ".join(row))


@torch.no_grad()
def vision_readouts() -> None:
    from infravla import geometry as geo
    from infravla.policy.vision import images_to_tensor
    from infravla.train import align
    from infravla.train.binding import load_vision

    enc, head = load_vision()
    views = align.render_views(30, 12345, 96, 64, progress=False)  # not the probe's held-out seed
    protos = []
    for imgs, labels, _ in views.values():
        cells = head(enc(images_to_tensor(imgs)))
        lab = torch.from_numpy(labels).flatten(1)
        protos.append(torch.stack([F.normalize(cells[lab == j].mean(0), dim=-1) for j in range(len(geo.OBJECT_KINDS))]))
    proto = F.normalize(protos[0] + protos[1], dim=-1).numpy()
    index = [geo.OBJECT_KINDS.index(k) for k in KINDS]  # the prototypes in KINDS order
    proto = proto[index]
    row = []
    for split, words in {"names": NAMES, **UNSEEN}.items():
        test = labelled(words)
        xt = language.embed([f"a {w}" for w, _ in test])
        hit = ((xt @ proto.T).argmax(1) == np.array([k for _, k in test])).mean()
        row.append(f"{split} {100 * hit:5.1f} %")
    print("vision    'a {}' nearest object prototype     " + "   ".join(row))


def main() -> None:
    sentence_readouts()
    word_readouts()
    vision_readouts()


if __name__ == "__main__":
    main()

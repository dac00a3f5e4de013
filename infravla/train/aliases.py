"""Training-time aliases for the four object names (an experiment towards paper Table III).

Trained on four names only, the language token's projection fits four points, and an unseen synonym
lands wherever MiniLM puts it. Replacing a share of the training instructions by an alias of the same
object makes the projection map a neighbourhood of each name along directions of real language, not
isotropic noise (which blurs the four names together; see docs/results.md). The vocabulary was written
down before any measurement and shares no word list with the synonym test split
(``infravla.tasks.generators.SYNONYMS``); the test checks the disjointness.
"""

from __future__ import annotations

import numpy as np
import torch

from infravla.geometry import OBJECT_NAMES
from infravla.tasks.scenario import default_instruction

TRAINING_ALIASES: dict[str, tuple[str, ...]] = {
    "forklift": ("fork truck", "forklift truck", "pallet truck", "fork lift", "pallet jack", "reach truck", "stacker"),
    "barrel": ("cask", "keg", "drum", "vat", "tun", "steel drum", "hogshead"),
    "box": ("carton", "case", "cardboard box", "parcel", "container", "cardboard carton", "chest"),
    "traffic_cone": ("pylon", "road cone", "cone", "marker cone", "orange cone", "traffic pylon", "street cone"),
}


class AliasTable:
    """The four canonical instruction embeddings and, per object, the embeddings of its aliases'
    instructions (same template as the canonical one), computed once."""

    def __init__(self, aliases: dict[str, tuple[str, ...]] = TRAINING_ALIASES):
        from infravla.policy import language

        self.kinds = sorted(aliases)
        unknown = set(self.kinds) - set(OBJECT_NAMES)
        if unknown:
            raise ValueError(f"aliases for unknown objects {sorted(unknown)} (known: {sorted(OBJECT_NAMES)})")
        self.canonical = torch.from_numpy(language.embed([default_instruction(k) for k in self.kinds]))
        template = default_instruction(self.kinds[0])[: -len(OBJECT_NAMES[self.kinds[0]])]
        self.alias = [torch.from_numpy(language.embed([template + w for w in aliases[k]])) for k in self.kinds]

    def kind_of(self, lang: torch.Tensor) -> torch.Tensor:
        """Per row, the index of the canonical instruction it is (to 1e-5), or -1 (pose goal, custom text)."""
        d = torch.cdist(lang.float(), self.canonical)
        best = d.argmin(dim=1)
        return torch.where(d.gather(1, best[:, None])[:, 0] < 1e-5, best, torch.full_like(best, -1))

    def apply(self, lang: torch.Tensor, share: float, rng: np.random.Generator) -> torch.Tensor:
        """Each row holding a canonical instruction is replaced, with probability ``share``, by one of
        its object's aliases drawn uniformly; other rows are untouched. Draws come from ``rng`` only."""
        kind = self.kind_of(lang)
        swap = rng.random(len(lang)) < share
        pick = rng.integers(0, 1 << 30, len(lang))
        out = lang.clone()
        for i in range(len(lang)):
            k = int(kind[i])
            if k >= 0 and swap[i]:
                out[i] = self.alias[k][int(pick[i]) % len(self.alias[k])]
        return out


# Training phrasings of "go to the {object}" (issue 36): verbs, polite forms, questions, extra words,
# word orders. Written before any training on them; disjoint, word for word after
# ``infravla.tasks.phrasings.normalise``, from the held-out ``phrasing`` and ``phrasing-blind`` splits
# (the test checks it). Two phrasings the blind split's writer also happened to write were dropped here.
TRAINING_PHRASINGS: tuple[str, ...] = (
    "move toward the {object}",  # the template of the recorded demonstrations, kept in the mix
    "go to the {object}",
    "go towards the {object}",
    "move to the {object}",
    "navigate toward the {object}",
    "head to the {object}",
    "head over to the {object} now",
    "travel to the {object}",
    "get to the {object}",
    "reach the {object}",
    "go find the {object}",
    "go near the {object}",
    "drive toward the {object}",
    "roll to the {object}",
    "make your way over to the {object}",
    "please go to the {object}",
    "please move to the {object}",
    "could you go to the {object}",
    "can you drive to the {object}?",
    "would you head to the {object} please",
    "go to the {object} please",
    "go to the {object} now",
    "now go to the {object}",
    "the {object} is your goal",
    "your target is the {object}",
    "go and stand by the {object}",
    "stop at the {object}",
    "park next to the {object}",
    "bring yourself to the {object}",
    "I'd like you to go to the {object}",
    "we need you at the {object}",
    "go over there to the {object}",
    "quickly move to the {object}",
    "carefully drive to the {object}",
    "move next to the {object}",
    "go up to the {object}",
    "where's the {object}? head there",
    "{object}: go there",
    "destination: {object}",
    "proceed toward the {object}",
    "your next goal is the {object}, go",
    "hey robot, go to the {object}",
    "go look for the {object}",
    "drive until you are at the {object}",
    "take yourself over to the {object}",
    "go see the {object}",
    "the {object} please",
    "i need to get to the {object}",
)


def typo(text: str, rng: np.random.Generator) -> str:
    """``text`` with two neighbouring letters of one word (4+ letters, not ``{object}``) swapped."""
    words = text.split(" ")
    spots = [i for i, w in enumerate(words) if len(w) >= 4 and "{" not in w and w.isalpha()]
    if not spots:
        return text
    i = spots[int(rng.integers(len(spots)))]
    j = int(rng.integers(len(words[i]) - 1))
    w = words[i]
    words[i] = w[:j] + w[j + 1] + w[j] + w[j + 2 :]
    return " ".join(words)


class PhrasingTable:
    """Per object, the embeddings of every training instruction that names it: each training phrasing
    and one typo variant of it (a fixed draw), with the object's name or one of its training aliases.
    ``apply`` replaces canonical instructions by one of these, so the language token sees the object
    said in many ways rather than in one template."""

    def __init__(
        self, phrasings=TRAINING_PHRASINGS, aliases: dict[str, tuple[str, ...]] = TRAINING_ALIASES, typo_seed: int = 0
    ):
        from infravla.policy import language
        from infravla.tasks.phrasings import phrase

        self.kinds = sorted(aliases)
        self.canonical = torch.from_numpy(language.embed([default_instruction(k) for k in self.kinds]))
        rng = np.random.default_rng(typo_seed)
        templates = list(phrasings) + [typo(t, rng) for t in phrasings]
        self.n_templates = len(templates)
        # [kind][word][template]: word 0 is the object's own name, 1.. its aliases
        self.bank = []
        for k in self.kinds:
            words = (OBJECT_NAMES[k],) + tuple(aliases[k])
            self.bank.append([torch.from_numpy(language.embed([phrase(t, w) for t in templates])) for w in words])

    kind_of = AliasTable.kind_of

    def apply(self, lang: torch.Tensor, share: float, alias_share: float, rng: np.random.Generator) -> torch.Tensor:
        """Each canonical row is replaced, with probability ``share``, by a training phrasing drawn
        uniformly, naming its object by an alias with probability ``alias_share`` (else by its name)."""
        kind = self.kind_of(lang)
        swap = rng.random(len(lang)) < share
        use_alias = rng.random(len(lang)) < alias_share
        pick_w = rng.integers(0, 1 << 30, len(lang))
        pick_t = rng.integers(0, self.n_templates, len(lang))
        out = lang.clone()
        for i in range(len(lang)):
            k = int(kind[i])
            if k >= 0 and swap[i]:
                words = self.bank[k]
                w = 1 + int(pick_w[i]) % (len(words) - 1) if use_alias[i] else 0
                out[i] = words[w][int(pick_t[i])]
        return out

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

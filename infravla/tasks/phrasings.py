"""Instructions as people type them: the held-out phrasing splits (issue 36, item 1).

Each phrasing is a template with ``{object}`` standing for the object's name ("barrel", "traffic cone").
Both lists were written down before any policy was trained on varied phrasings, and no phrasing here
is used in training: ``infravla.train.aliases.TRAINING_PHRASINGS`` is disjoint from both after
``normalise`` (lower case, punctuation and extra spaces dropped), and so are the stage-0 alignment
templates; ``tests/test_train.py`` checks it.

- ``TEST_PHRASINGS`` (split ``phrasing``): written by us, one or more per kind of variation the issue
  names: other verbs, other word orders, polite requests, questions, extra words, capitals, one typo.
- ``BLIND_PHRASINGS`` (split ``phrasing-blind``): written by a helper who saw neither this repository
  nor our training phrasings ("phrasings nobody on the team wrote"), kept verbatim.
"""

from __future__ import annotations

import re

TEST_PHRASINGS: tuple[str, ...] = (
    "drive over to the {object}",  # other verbs
    "head for the {object}",
    "approach the {object}",
    "the {object}, go there",  # word order
    "to the {object}, please",
    "kindly steer to the {object}",  # polite
    "could you take me to the {object}?",  # questions
    "can you find the {object}?",
    "where is the {object}? go there",
    "robot, I need you to go over to the {object} right now",  # extra words
    "ok so drive up to the {object} and stop next to it",
    "GO STRAIGHT TO THE {object}",  # capitals
    "Move Up Close To The {object}",
    "plaese go over to the {object}",  # one typo
    "proceed to where the {object} is",
    "I want the robot at the {object}",
)

BLIND_PHRASINGS: tuple[str, ...] = (
    "Drive to the {object}.",
    "Please head over to the {object}",
    "Can you go over to the {object}?",
    "I need you to drive up to that {object} near the shelves.",
    "navigate to the {object} pls",
    "{object}, go there now",
    "DRIVE OVER TO THE {object} NOW",
    "Could you please make your way to the {object}?",
    "robot, approach the {object}",
    "Find the {object} and stop next to it.",
    "Head Toward The {object}",
    "The {object} over there, drive to it.",
    "Would you mind rolling over to the {object}?",
    "go twoards the {object}",
    "Next stop: the {object}.",
    "I want you at the {object} ASAP",
    "Where is the {object}? Go there.",
    "Please proceed to the nearest {object}, thank you.",
    "hey can u get to the {object} quick",
    "Navigate Over To The {object}",
    "{object} is your target, go!",
    "Go and park beside the {object}!",
    "Plese drive close to the {object}",
    "APPROACH THE {object} SLOWLY.",
)

PHRASING_SPLITS = {"phrasing": TEST_PHRASINGS, "phrasing-blind": BLIND_PHRASINGS}


def normalise(text: str) -> str:
    """The form two phrasings are compared in: lower case, words only (the language encoder is uncased)."""
    return " ".join(re.findall(r"[a-z0-9{}]+", text.lower()))


def phrase(template: str, name: str) -> str:
    """The instruction: ``template`` with the object's name in it, in upper case when the template is."""
    letters = template.replace("{object}", "")
    return template.format(object=name.upper() if letters.isupper() else name)

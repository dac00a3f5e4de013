"""One wording for the outcome of a rollout, in plain English.

Every place that tells a person how a rollout went (the workbench's Rollout page, its counterfactual
swap, anything else that shows an outcome) words it through :func:`describe_outcome`, so a run that hit
a blocker is called a collision everywhere, the aisles read "through WS then EN" and the scenario is
named by the name it ran under. The machine-readable form stays ``RolloutRecord.to_dict()`` /
``viz.recording.outcome``.
"""

from __future__ import annotations

from infravla import floorplan as fp
from infravla import geometry as geo

COLLISION_REACH_M = 0.5  # an obstacle this far from the last free pose (beyond the robot radius) is the one hit


def aisles_phrase(aisles) -> str:
    """``["WS", "EN"]`` -> ``"through WS then EN"``; ``[]`` -> ``"through no aisle"``."""
    aisles = list(aisles or ())
    if not aisles:
        return "through no aisle"
    return "through " + " then ".join(aisles)


def scenario_label(scenario) -> str:
    """The name a scenario ran under, or what it is when it has none."""
    return scenario.name or f"an unnamed {scenario.task} scenario"


def collided_with(scenario, pose) -> str:
    """What a rollout that ended in a collision at ``pose`` (its last free pose) ran into, in words."""
    x, y = float(pose[0]), float(pose[1])
    obstacles = scenario.obstacles()
    shapes = obstacles.shapes
    best, d_best = None, float(geo.wall_distance(x, y, obstacles.floor))
    for sh in shapes:
        d = float(sh.distance(x, y))
        if d < d_best:
            best, d_best = sh, d
    if d_best > fp.ROBOT_RADIUS + COLLISION_REACH_M:
        return "an obstacle"
    return "the hall's wall" if best is None else geo.shape_words(best.label)


def _blocker_owner(thing: str, a, b, letters=("A", "B")) -> str:
    """ "the blocker in WS" -> "A's blocker in WS" when only A (not B) blocks WS, and so on."""
    if not thing.startswith("the blocker in ") or b is None:
        return thing
    aisle = thing.rsplit(" ", 1)[1]
    in_a, in_b = aisle in a.blocked_aisles, aisle in b.blocked_aisles
    if in_a and not in_b:
        return f"{letters[0]}'s blocker in {aisle}"
    if in_b and not in_a:
        return f"{letters[1]}'s blocker in {aisle}"
    return thing


def _quarter_phrase(q) -> str:
    names = {"EN": "north-east", "ES": "south-east", "WN": "north-west", "WS": "south-west"}
    return f"the {names[q]} quarter" if q in names else "near the hall's centre lines"


def verdict(record) -> str:
    """One word for how a rollout ended: success, collision, stopped or timeout."""
    if record.success:
        return "success"
    if record.collision:
        return "collision"
    if record.extra.get("stopped"):
        return "stopped"
    return "timeout"


def describe_outcome(
    record, swap: tuple | None = None, follows: dict | None = None, letters: tuple[str, str] = ("A", "B")
) -> str:
    """How ``record`` (a ``RolloutRecord``) went, in one or two sentences of Markdown.

    Says success or not and why not (collision, with what; timeout; stopped), which aisles it went
    through against A*'s route, and the scenario it ran on. For the closed-loop counterfactual swap pass
    ``swap=(a, b)`` (A driven, B's ceiling views shown) and ``follows``, the result of
    ``probes.counterfactual.swap_follows`` (a layer above this one, so the caller computes it): it then also says whose way it
    went, A's (its own on-board view), B's (the ceiling cameras it was shown) or neither. ``letters``
    renames A and B (when B's robot is driven with A's views, say).
    """
    sc = record.scenario
    secs = record.steps / fp.DECISION_HZ
    v = verdict(record)
    steps = f"{record.steps} steps ({secs:.1f} s)"
    a, b = swap if swap is not None else (sc, None)
    if v == "success":
        head = f"**Success**: reached the {'target' if sc.task == 'semantic' else 'goal'} after {steps}"
    elif v == "collision":
        head = f"**Failure: collision** with {_blocker_owner(collided_with(sc, record.poses[-1]), a, b, letters)} after {steps}"
    elif v == "stopped":
        head = f"**Stopped** after {steps}, before it arrived"
    else:
        head = f"**Failure: timeout**: still on its way when the step limit ran out, after {steps}"
    taken, astar = list(record.aisles), list(record.astar_aisles)
    if taken == astar:
        route = f"it went {aisles_phrase(taken)}, A*'s route"
    elif taken and taken == astar[: len(taken)]:
        route = f"it went {aisles_phrase(taken)}, on A*'s route {aisles_phrase(astar)} so far"
    else:
        route = f"it went {aisles_phrase(taken)}; A*'s route goes {aisles_phrase(astar)}"
    if swap is None:
        return f"{head} on `{scenario_label(sc)}`: {route}."
    if follows is None:
        raise ValueError(
            "a swap's outcome needs `follows`, from infravla.probes.counterfactual.swap_follows(a, b, record)"
        )
    text = (
        f"{head} on `{scenario_label(a)}` ({letters[0]}), seeing the ceiling views of `{scenario_label(b)}` "
        f"({letters[1]}). {_whose_way(follows, a, record, *letters)}"
    )
    return text


def _whose_way(f: dict, a, record, A: str = "A", B: str = "B") -> str:
    """The closed-loop swap's verdict: whose way the rollout of A, seeing B's ceiling views, went (``A``, ``B``:
    the letters to call them by)."""
    if a.task == "semantic":
        where = f"It ended in {_quarter_phrase(f['taken'])}"
        own, theirs = f"{A}'s target is in {_quarter_phrase(f['own'])}", f"{B}'s in {_quarter_phrase(f['swapped'])}"
    else:
        where = f"It went {aisles_phrase(f['taken'])}"
        own, theirs = f"{A}'s route goes {aisles_phrase(f['own'])}", f"{B}'s {aisles_phrase(f['swapped'])}"
    if f["follows"] == "cctv":
        who = f"**{B}'s way**: it followed the ceiling cameras it was shown ({B}'s)"
    elif f["follows"] == "onboard":
        who = (
            f"**{A}'s way**: it followed its own on-board camera ({A}'s scene), not the ceiling "
            f"cameras ({B}'s): a copycat"
        )
    else:
        who = f"**neither** {A}'s way nor {B}'s"
        taken = list(f["taken"]) if a.task == "spatial" else []
        on_b = taken and taken == list(f["swapped"])[: len(taken)]
        on_a = taken and taken == list(f["own"])[: len(taken)]
        if on_b and not on_a and not record.success:
            who += f" in full, though it was on {B}'s route when it ended: it was following {B}'s cameras"
        elif on_a and not on_b and not record.success:
            who += f" in full, though it was on {A}'s route when it ended: it was following its own on-board view"
    return f"{where}; {own}, {theirs}: {who}."


def describe_instruction(text: str, vocabulary, target: str) -> tuple[str, bool]:
    """What a policy with ``instruction_vocabulary`` makes of a typed instruction, as one line, and whether
    that is not the scenario's ``target`` object (the robot will head for something else)."""
    from infravla.policy import language
    from infravla.tasks.scenario import default_instruction

    if not text.strip():
        return "no instruction: the policy is told nothing about the target", True
    if text in vocabulary:
        return f"the policy was trained on this instruction: “{text}”", text != default_instruction(target)
    heard, cos = language.nearest(text, vocabulary)
    line = f"the policy hears it as “{heard}”, the nearest of the {len(vocabulary)} instructions it knows (cosine {cos:.2f})"
    return line, heard != default_instruction(target)

"""The semantic and spatial scenario generators, the fixed test sets and the OOD splits (paper §IV-B/C).

Every draw comes from a ``numpy.random.Generator`` seeded from (seed, index) through
``SeedSequence``, so scene *i* of seed *s* is the same whichever worker draws it and in whatever order.

Every generator takes the facility (``facility=``, the paper's by default) and draws from its layout
(``layout``): its aisles and rows, its end areas, the blocking patterns its rows allow. The paper's
facility gives the paper's placements, patterns and test sets, draw for draw.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from infravla import floorplan as fp
from infravla import geometry as geo
from infravla.tasks.phrasings import PHRASING_SPLITS, phrase
from infravla.tasks.scenario import Blocker, PlacedObject, Pose2D, Scenario, default_instruction

# --- semantic -------------------------------------------------------------------------------
# Held out by the semantic OOD split (paper: "the forklift in the top-left aisle"; top = north, left = west).
OOD_SEMANTIC_FORKLIFT_AISLE = "WN"
LATERAL_JITTER = 0.8  # m: objects stand within this of the aisle's centre line
END_MARGIN = 0.3  # m: an object's footprint stays this far inside its half of the aisle

# Paper Table III: two unseen synonyms per training noun.
SYNONYMS: dict[str, tuple[str, str]] = {
    "forklift": ("lift truck", "vehicle"),
    "barrel": ("canister", "oil drum"),
    "box": ("package", "crate"),
    "traffic_cone": ("safety cone", "witch's hat"),
}


# Not in the paper: six words per object written by a helper who saw neither this repository nor the
# training aliases (told only which words not to use), kept verbatim; split ``synonyms-blind``, 24 x 4.
BLIND_SYNONYMS: dict[str, tuple[str, ...]] = {
    "forklift": ("hi-lo", "towmotor", "hyster", "yellow loader", "counterbalance truck", "materials handler"),
    "barrel": ("blue cylinder", "steel tank", "water butt", "firkin", "metal tub", "blue bin"),
    "box": ("cardboard", "corrugated", "shipper", "brown cube", "tote", "mailer"),
    "traffic_cone": ("bollard", "delineator", "channelizer", "dunce cap", "orange marker", "striped marker"),
}


@dataclass(frozen=True)
class Layout:
    """What the tasks draw from in one facility: derived from its file, so a new floor plan needs no code."""

    facility: fp.Facility
    aisles: tuple[str, ...]  # in the file's order
    patterns: tuple[tuple[str, ...], ...]  # none, each aisle alone, then one aisle in every row
    ood_patterns: tuple[tuple[str, ...], ...]  # held out by the spatial OOD split
    ood_forklift_aisle: str  # the semantic OOD split: the forklift never stands here in training
    start_area: str  # the end area spatial starts lie in (westmost)
    goal_area: str  # the end area spatial goals lie in (eastmost)
    test_ys: tuple[float, ...]  # the spatial test set's start and goal y positions
    prefix: str  # scenario names: "" in the paper's facility, "NAME-" in another


@functools.lru_cache(maxsize=16)
def layout(facility: fp.Facility = fp.PAPER) -> Layout:
    """The task layout of ``facility``. For the paper's: its nine patterns (none, WN, WS, EN, ES, then one
    aisle in each row), EN and WS+ES held out, the forklift held out of WN, starts west, goals east, test
    starts and goals at y = -4, 0, 4 m."""
    f = facility
    aisles = f.aisle_names
    singles = [(a,) for a in aisles]
    rows = [r for r in f.rows.values() if len(r) >= 2]  # a row of one aisle has no detour: never blocked whole
    per_row = [tuple(c) for c in itertools.product(*rows)] if len(rows) >= 2 else []
    patterns = ((),) + tuple(singles) + tuple(per_row)
    # The paper's held-out patterns, as a rule: the third single aisle and the last one-per-row pattern
    ood = tuple(p for p in (singles[2] if len(singles) > 2 else None, per_row[-1] if per_row else None) if p)
    ends = sorted((n for n, k in f.area_kinds.items() if k == "end"), key=lambda n: f.areas[n].center[0])
    if len(ends) < 2:
        raise ValueError(f"facility {f.name}: the spatial task needs two end areas (kind 'end'), it has {len(ends)}")
    k = float(round(f.hall_width / 2 - 3))  # whole metres, 3 m inside the side walls (the paper's 4 m)
    return Layout(
        f, aisles, patterns, ood, aisles[0], ends[0], ends[-1], (-k, 0.0, k), "" if f is fp.PAPER else f"{f.name}-"
    )


def rng_for(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream), int(index)]))


def _place_object(rng: np.random.Generator, kind: str, aisle: str, facility: fp.Facility = fp.PAPER) -> PlacedObject:
    spec = geo.OBJECT_SPECS[kind]
    lo, hi = facility.aisle_outer_half(aisle)
    # A forklift stands along the aisle; other objects at any yaw: keep the footprint's x extent inside.
    if kind == "forklift":
        yaw = float(rng.choice([0.0, math.pi]))
    elif spec.shape == "box":
        yaw = float(rng.uniform(-math.pi, math.pi))
    else:
        yaw = 0.0
    sh = geo.object_shape(kind, 0.0, 0.0, yaw)
    x0, y0, x1, y1 = sh.bounds()
    x = float(rng.uniform(lo - x0 + END_MARGIN, hi - x1 - END_MARGIN))
    cy = facility.aisles[aisle].center[1]
    y = float(cy + rng.uniform(-LATERAL_JITTER, LATERAL_JITTER))
    return PlacedObject(kind, round(x, 3), round(y, 3), round(yaw, 4))


def semantic_assignments(ood: str = "all", facility: fp.Facility = fp.PAPER) -> list[tuple[str | None, ...]]:
    """Object-to-aisle assignments as tuples of object kinds in the facility's aisle order (None: an empty
    aisle, where there are more aisles than object kinds).

    ``ood``: "all" (the paper's facility: 24), "train" (18: forklift never in the held-out aisle),
    "held_out" (6).
    """
    kinds, aisles = facility.object_kinds, facility.aisle_names
    if len(aisles) < len(kinds):
        raise ValueError(
            f"facility {facility.name}: {len(kinds)} object kinds need as many aisles, it has {len(aisles)}"
        )
    # permutations of the kinds padded with empty aisles, each distinct one once, in itertools' order
    # (with as many aisles as kinds, as in the paper's facility, exactly itertools.permutations(kinds))
    padded = tuple(kinds) + (None,) * (len(aisles) - len(kinds))
    perms = list(dict.fromkeys(itertools.permutations(padded)))
    k = aisles.index(layout(facility).ood_forklift_aisle)
    if ood == "train":
        return [a for a in perms if a[k] != "forklift"]
    if ood == "held_out":
        return [a for a in perms if a[k] == "forklift"]
    return perms


def semantic_scene(
    rng: np.random.Generator, ood: str = "all", facility: fp.Facility = fp.PAPER
) -> tuple[PlacedObject, ...]:
    """One scene: a random assignment of the objects to the aisles (one per aisle), each in the outer half."""
    assignments = semantic_assignments(ood, facility)
    kinds = assignments[int(rng.integers(len(assignments)))]
    return tuple(
        _place_object(rng, kind, aisle, facility)
        for kind, aisle in zip(kinds, facility.aisle_names)
        if kind is not None
    )


def semantic_scenarios(
    objects, name: str, seed: int | None = None, instructions: dict | None = None, facility: fp.Facility = fp.PAPER
) -> list[Scenario]:
    """The scene's scenarios, one per target (the counterfactual set)."""
    start = Pose2D(*facility.semantic_start)
    out = []
    for o in objects:
        instr = (instructions or {}).get(o.kind, default_instruction(o.kind))
        out.append(
            Scenario(
                "semantic", start, tuple(objects), (), o.kind, instr, None, f"{name}-{o.kind}", seed, facility.source
            )
        )
    return out


def sample_semantic(seed: int, index: int = 0, ood: str = "all", facility: fp.Facility = fp.PAPER) -> list[Scenario]:
    rng = rng_for(seed, index, stream=1)
    name = f"{layout(facility).prefix}semantic-s{seed}-{index:05d}"
    return semantic_scenarios(semantic_scene(rng, ood, facility), name, seed, facility=facility)


# --- spatial --------------------------------------------------------------------------------
# The nine blocking patterns: none, one of four aisles, one aisle in each row.
PATTERNS: tuple[tuple[str, ...], ...] = (
    (),
    ("WN",),
    ("WS",),
    ("EN",),
    ("ES",),
    ("WN", "EN"),
    ("WN", "ES"),
    ("WS", "EN"),
    ("WS", "ES"),
)
# Held out by the spatial OOD split: one single-aisle pattern, one with an aisle blocked in each row.
OOD_SPATIAL_PATTERNS: tuple[tuple[str, ...], ...] = (("EN",), ("WS", "ES"))
START_MARGIN = 1.0  # m from the end area's walls and from its boundary with the aisles
START_YAW_JITTER = math.radians(30)


def blocker_x_range(aisle: str, facility: fp.Facility = fp.PAPER) -> tuple[float, float]:
    """Where a blocker's barrier may stand so that the whole blocker lies in the aisle's far third."""
    lo, hi = facility.aisle_far_third(aisle)
    x0, x1 = geo.blocker_extent(0.0)
    return lo - x0, hi - x1


def _end_area_pose(rng: np.random.Generator, area: str, yaw_center: float, facility: fp.Facility = fp.PAPER) -> Pose2D:
    r = facility.areas[area]
    x = rng.uniform(r.x0 + START_MARGIN, r.x1 - START_MARGIN)
    y = rng.uniform(r.y0 + START_MARGIN, r.y1 - START_MARGIN)
    yaw = yaw_center + rng.uniform(-START_YAW_JITTER, START_YAW_JITTER)
    return Pose2D(round(float(x), 3), round(float(y), 3), round(float(yaw), 4))


def spatial_blockers(pattern: tuple[str, ...], xs: dict[str, float]) -> tuple[Blocker, ...]:
    return tuple(Blocker(a, xs[a]) for a in pattern)


def spatial_scene(rng: np.random.Generator, facility: fp.Facility = fp.PAPER):
    """Start (west end area, facing roughly east), goal (east end area) and a blocker x per aisle."""
    lay = layout(facility)
    start = _end_area_pose(rng, lay.start_area, 0.0, facility)
    goal = _end_area_pose(rng, lay.goal_area, 0.0, facility)
    xs = {a: round(float(rng.uniform(*blocker_x_range(a, facility))), 3) for a in facility.aisle_names}
    return start, goal, xs


def spatial_scenario(
    start: Pose2D, goal: Pose2D, pattern, xs, name: str, seed: int | None = None, facility: fp.Facility = fp.PAPER
) -> Scenario:
    blockers = spatial_blockers(tuple(pattern), xs)
    return Scenario("spatial", start, (), blockers, None, None, goal, name, seed, facility.source)


def every_blocker_obstacles(xs: dict[str, float], facility: fp.Facility = fp.PAPER) -> geo.Obstacles:
    """The obstacles with a blocker in every aisle (at ``xs``): a start clear of them is free whatever the
    blocking pattern (the any-start scenes and the ``anystart`` split draw from it)."""
    every = spatial_blockers(facility.aisle_names, xs)
    return Scenario("spatial", Pose2D(*facility.semantic_start), blockers=every, facility=facility.source).obstacles()


def pattern_name(pattern) -> str:
    return "+".join(pattern) if pattern else "none"


# --- any start pose (issue 36: the paper's fixed starts are a limitation, not a rule) ----------------
START_KINDS = ("free", "shelf_end", "wall")
START_CLEARANCE = fp.ROBOT_RADIUS + 0.1  # m, robot centre to the nearest obstacle: the disc 10 cm clear
NEAR_M = 0.5  # m, "near": the robot's disc within this of a shelf end or a wall


def start_kind_ok(x: float, y: float, obstacles: geo.Obstacles, kind: str, facility: fp.Facility = fp.PAPER) -> bool:
    """Whether (x, y) is a start of ``kind``: ``free`` anywhere clear, ``shelf_end`` beside the short
    end of a shelf, ``wall`` beside the hall's wall, each with the disc within ``NEAR_M`` of it."""
    if float(obstacles.distance(x, y)) < START_CLEARANCE:
        return False
    near = fp.ROBOT_RADIUS + NEAR_M
    if kind == "free":
        return True
    if kind == "wall":
        return float(geo.wall_distance(x, y, facility.floor)) <= near
    if kind == "shelf_end":
        return any(
            r.y0 <= y <= r.y1 and (r.x0 - near <= x < r.x0 or r.x1 < x <= r.x1 + near)
            for r in facility.shelves.values()
        )
    raise ValueError(f"unknown start kind {kind!r} ({', '.join(START_KINDS)})")


def any_start(
    rng: np.random.Generator,
    obstacles: geo.Obstacles,
    kind: str = "free",
    toward: tuple[float, float] | None = None,
    facility: fp.Facility = fp.PAPER,
) -> Pose2D:
    """A start of ``kind`` on the free floor (rejection sampling, uniform over the allowed area) and a
    heading uniform in every direction, or, given ``toward`` (x, y), facing away from it (within 30 deg)."""
    m = START_CLEARANCE
    for _ in range(100_000):
        x = float(rng.uniform(facility.x_min + m, facility.x_max - m))
        y = float(rng.uniform(facility.y_min + m, facility.y_max - m))
        if start_kind_ok(x, y, obstacles, kind, facility):
            break
    else:  # pragma: no cover - the allowed areas are metres wide
        raise RuntimeError(f"no {kind} start found")
    if toward is None:
        yaw = float(rng.uniform(-math.pi, math.pi))
    else:
        yaw = math.atan2(toward[1] - y, toward[0] - x) + math.pi + float(rng.uniform(-math.pi / 6, math.pi / 6))
    return Pose2D(round(x, 3), round(y, 3), round(float(fp.wrap_angle(yaw)), 4))


def facing_away(start: Pose2D, toward: tuple[float, float], min_deg: float = 120.0) -> bool:
    """Whether the start heading points at least ``min_deg`` away from the direction to ``toward``."""
    to = math.atan2(toward[1] - start.y, toward[0] - start.x)
    return abs(fp.wrap_angle(start.yaw - to)) >= math.radians(min_deg)


# --- fixed test sets ------------------------------------------------------------------------
TEST_SEED = 20_260_421  # disjoint from any training seed stream (stream 7)
N_SEMANTIC_TEST_SCENES = 13  # x 4 instructions (paper: 13 scenes, 50 rollouts after discarding 2)
N_SEMANTIC_OOD_SCENES = 34  # forklift in the held-out aisle (paper: 34 forklift + 103 other rollouts)
SPATIAL_TEST_STARTS_Y = (-4.0, 0.0, 4.0)
SPATIAL_TEST_GOALS_Y = (-4.0, 0.0, 4.0)


def _test_scenes(facility: fp.Facility = fp.PAPER) -> list[tuple[PlacedObject, ...]]:
    """The objects of the 13 semantic test scenes (the ``test`` split; ``phrasing`` and ``anystart`` reuse them)."""
    return [semantic_scene(rng_for(TEST_SEED, i, stream=7), facility=facility) for i in range(N_SEMANTIC_TEST_SCENES)]


def _word_split(
    words_of: dict[str, tuple[str, ...]], tag: str, reps: int, stream: int, facility: fp.Facility = fp.PAPER
) -> list[Scenario]:
    """Each word as "move toward the {word}", ``reps`` rollouts with the named object in each aisle."""
    out = []
    j = 0
    pre = layout(facility).prefix
    for kind, words in words_of.items():
        if kind not in facility.object_kinds:
            continue
        for word in words:
            for aisle in facility.aisle_names:
                for rep in range(reps):
                    rng = rng_for(TEST_SEED, j, stream=stream)
                    j += 1
                    # Draw assignments until the named object stands in this aisle.
                    while True:
                        objs = semantic_scene(rng, facility=facility)
                        if facility.aisle_at(*next((o.x, o.y) for o in objs if o.kind == kind)) == aisle:
                            break
                    slug = word.replace(" ", "_").replace("'", "")
                    name = f"{pre}semantic-{tag}-{slug}-{aisle}-{rep}"
                    sc = semantic_scenarios(objs, name, TEST_SEED, {kind: f"move toward the {word}"}, facility)
                    out.append(next(s for s in sc if s.target == kind))
    return out


def semantic_testset(split: str = "test", facility: fp.Facility = fp.PAPER) -> list[Scenario]:
    """``test``: 13 scenes x 4; ``ood``: 34 held-out scenes x 4; ``synonyms``: 8 words x 12 (3 per aisle);
    ``synonyms-blind``: 24 words x 4 (one per aisle); ``anystart``: 48 starts anywhere (``anystart_scenarios``);
    ``phrasing`` / ``phrasing-blind``: 16 / 24 held-out phrasings x 12 (three test scenes' 4 targets)."""
    pre = layout(facility).prefix
    if split == "test":
        out = []
        for i, objs in enumerate(_test_scenes(facility)):
            out += semantic_scenarios(objs, f"{pre}semantic-test-{i:03d}", TEST_SEED, facility=facility)
        return out
    if split == "ood":
        out = []
        for i in range(N_SEMANTIC_OOD_SCENES):
            objs = semantic_scene(rng_for(TEST_SEED, i, stream=8), ood="held_out", facility=facility)
            out += semantic_scenarios(objs, f"{pre}semantic-ood-{i:03d}", TEST_SEED, facility=facility)
        return out
    if split == "synonyms":
        return _word_split(SYNONYMS, "syn", reps=3, stream=9, facility=facility)
    if split == "synonyms-blind":
        return _word_split(BLIND_SYNONYMS, "synblind", reps=1, stream=12, facility=facility)
    if split in PHRASING_SPLITS:
        # Phrasing p: the 4 scenarios of test scenes 3p, 3p+1, 3p+2 (mod 13), 12 rollouts, 3 per object.
        scenes = _test_scenes(facility)
        out = []
        for p, template in enumerate(PHRASING_SPLITS[split]):
            for j in range(3):
                i = (3 * p + j) % N_SEMANTIC_TEST_SCENES
                objs = scenes[i]
                instr = {o.kind: phrase(template, geo.OBJECT_NAMES[o.kind]) for o in objs}
                name = f"{pre}semantic-{split}-p{p:02d}-{i:03d}"
                out += semantic_scenarios(objs, name, TEST_SEED, instr, facility)
        return out
    if split == "anystart":
        return [sc for sc, _ in anystart_scenarios("semantic", facility)]
    raise ValueError(
        f"unknown semantic split {split!r} (test, ood, synonyms, synonyms-blind, {', '.join(PHRASING_SPLITS)}, anystart)"
    )


def spatial_testset(split: str = "test", facility: fp.Facility = fp.PAPER) -> list[Scenario]:
    """``test``: the systematic scenarios (every blocking pattern but none x 3 starts x 3 goals; the paper's
    facility: 8 x 9 = 72); ``ood``: those whose pattern the OOD split holds out of training."""
    if split == "anystart":
        return [sc for sc, _ in anystart_scenarios("spatial", facility)]
    if split not in ("test", "ood"):
        raise ValueError(f"unknown spatial split {split!r} (test, ood, anystart)")
    lay = layout(facility)
    sx, gx = facility.areas[lay.start_area].center[0], facility.areas[lay.goal_area].center[0]
    xs = {a: round(float(np.mean(blocker_x_range(a, facility))), 3) for a in facility.aisle_names}
    out = []
    for pattern in lay.patterns[1:]:
        if split == "ood" and pattern not in lay.ood_patterns:
            continue
        for si, sy in enumerate(lay.test_ys):
            for gi, gy in enumerate(lay.test_ys):
                name = f"{lay.prefix}spatial-{split}-{pattern_name(pattern)}-s{si}-g{gi}"
                start, goal = Pose2D(sx, sy, 0.0), Pose2D(gx, gy, 0.0)
                out.append(spatial_scenario(start, goal, pattern, xs, name, TEST_SEED, facility))
    return out


N_ANYSTART = 48  # scenarios per task


def anystart_start(j: int) -> tuple[str, bool]:
    """Scenario ``j`` of the ``anystart`` split: its start kind (cycling through ``START_KINDS``) and whether
    it faces away from its goal (every other one; the rest take any heading)."""
    return START_KINDS[j % 3], j % 2 == 0


def anystart_scenarios(task: str, facility: fp.Facility = fp.PAPER) -> list[tuple[Scenario, str]]:
    """The ``anystart`` split with each scenario's start kind: 48 scenarios whose starts cycle through
    ``START_KINDS`` (a third beside a shelf end, a third beside a wall), every other one facing away from
    its goal (the target object or the goal pose), the rest in any heading. Semantic: the test scenes'
    objects, one scenario per (scene, target); spatial: the test set's 8 blocking patterns x 6, goals in
    the east end area as in the test set."""
    out = []
    lay = layout(facility)
    if task == "semantic":
        scenes = _test_scenes(facility)
        n = len(scenes[0])  # objects (so targets) per scene: the paper's 4
        for j in range(N_ANYSTART):
            objs = scenes[j // n % N_SEMANTIC_TEST_SCENES]
            base = semantic_scenarios(objs, f"{lay.prefix}semantic-anystart-{j:03d}", TEST_SEED, facility=facility)[
                j % n
            ]
            target = next(o for o in objs if o.kind == base.target)
            kind, away = anystart_start(j)
            rng = rng_for(TEST_SEED, j, stream=10)
            toward = (target.x, target.y) if away else None
            start = any_start(rng, base.obstacles(), kind, toward, facility)
            out.append((base.with_start(start), kind))
        return out
    if task == "spatial":
        east = facility.areas[lay.goal_area]
        xs = {a: round(float(np.mean(blocker_x_range(a, facility))), 3) for a in facility.aisle_names}
        every = every_blocker_obstacles(xs, facility)
        m = len(lay.patterns) - 1  # the paper's 8
        for j in range(N_ANYSTART):
            pattern = lay.patterns[1 + j % m]
            goal = Pose2D(east.center[0], lay.test_ys[j // m % 3], 0.0)
            kind, away = anystart_start(j)
            rng = rng_for(TEST_SEED, j, stream=11)
            # clear of every aisle's blocker, so the start is free whatever the pattern
            start = any_start(rng, every, kind, (goal.x, goal.y) if away else None, facility)
            name = f"{lay.prefix}spatial-anystart-{j:03d}-{pattern_name(pattern)}"
            out.append((spatial_scenario(start, goal, pattern, xs, name, TEST_SEED, facility), kind))
        return out
    raise ValueError(f"unknown task {task!r}")


def testset(task: str, split: str = "test", facility: fp.Facility = fp.PAPER) -> list[Scenario]:
    if task == "semantic":
        return semantic_testset(split, facility)
    if task == "spatial":
        return spatial_testset(split, facility)
    raise ValueError(f"unknown task {task!r}")

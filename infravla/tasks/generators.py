"""The semantic and spatial scenario generators, the fixed test sets and the OOD splits (paper §IV-B/C).

Every draw comes from a ``numpy.random.Generator`` seeded from (seed, index) through
``SeedSequence``, so scene *i* of seed *s* is the same whichever worker draws it and in whatever order.
"""

from __future__ import annotations

import itertools
import math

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


def rng_for(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(stream), int(index)]))


def _place_object(rng: np.random.Generator, kind: str, aisle: str) -> PlacedObject:
    spec = geo.OBJECT_SPECS[kind]
    lo, hi = fp.aisle_outer_half(aisle)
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
    cy = fp.AISLES[aisle].center[1]
    y = float(cy + rng.uniform(-LATERAL_JITTER, LATERAL_JITTER))
    return PlacedObject(kind, round(x, 3), round(y, 3), round(yaw, 4))


def semantic_assignments(ood: str = "all") -> list[tuple[str, ...]]:
    """Object-to-aisle assignments as tuples of object kinds in AISLE_NAMES order.

    ``ood``: "all" (24), "train" (18: forklift never in the held-out aisle), "held_out" (6).
    """
    perms = list(itertools.permutations(geo.OBJECT_KINDS))
    k = fp.AISLE_NAMES.index(OOD_SEMANTIC_FORKLIFT_AISLE)
    if ood == "train":
        return [a for a in perms if a[k] != "forklift"]
    if ood == "held_out":
        return [a for a in perms if a[k] == "forklift"]
    return perms


def semantic_scene(rng: np.random.Generator, ood: str = "all") -> tuple[PlacedObject, ...]:
    """One scene: a random assignment of the four objects to the four aisles, each in the outer half."""
    assignments = semantic_assignments(ood)
    kinds = assignments[int(rng.integers(len(assignments)))]
    return tuple(_place_object(rng, kind, aisle) for kind, aisle in zip(kinds, fp.AISLE_NAMES))


def semantic_scenarios(objects, name: str, seed: int | None = None, instructions: dict | None = None) -> list[Scenario]:
    """The scene's four scenarios, one per target (the counterfactual set)."""
    start = Pose2D(*fp.SEMANTIC_START)
    out = []
    for o in objects:
        instr = (instructions or {}).get(o.kind, default_instruction(o.kind))
        out.append(Scenario("semantic", start, tuple(objects), (), o.kind, instr, None, f"{name}-{o.kind}", seed))
    return out


def sample_semantic(seed: int, index: int = 0, ood: str = "all") -> list[Scenario]:
    rng = rng_for(seed, index, stream=1)
    return semantic_scenarios(semantic_scene(rng, ood), f"semantic-s{seed}-{index:05d}", seed)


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


def blocker_x_range(aisle: str) -> tuple[float, float]:
    """Where a blocker's barrier may stand so that the whole blocker lies in the aisle's far third."""
    lo, hi = fp.aisle_far_third(aisle)
    x0, x1 = geo.blocker_extent(0.0)
    return lo - x0, hi - x1


def _end_area_pose(rng: np.random.Generator, area: str, yaw_center: float) -> Pose2D:
    r = fp.OPEN_AREAS[area]
    x = rng.uniform(r.x0 + START_MARGIN, r.x1 - START_MARGIN)
    y = rng.uniform(r.y0 + START_MARGIN, r.y1 - START_MARGIN)
    yaw = yaw_center + rng.uniform(-START_YAW_JITTER, START_YAW_JITTER)
    return Pose2D(round(float(x), 3), round(float(y), 3), round(float(yaw), 4))


def spatial_blockers(pattern: tuple[str, ...], xs: dict[str, float]) -> tuple[Blocker, ...]:
    return tuple(Blocker(a, xs[a]) for a in pattern)


def spatial_scene(rng: np.random.Generator):
    """Start (west end area, facing roughly east), goal (east end area) and a blocker x per aisle."""
    start = _end_area_pose(rng, "west", 0.0)
    goal = _end_area_pose(rng, "east", 0.0)
    xs = {a: round(float(rng.uniform(*blocker_x_range(a))), 3) for a in fp.AISLE_NAMES}
    return start, goal, xs


def spatial_scenario(start: Pose2D, goal: Pose2D, pattern, xs, name: str, seed: int | None = None) -> Scenario:
    return Scenario("spatial", start, (), spatial_blockers(tuple(pattern), xs), None, None, goal, name, seed)


def every_blocker_obstacles(xs: dict[str, float]) -> geo.Obstacles:
    """The obstacles with a blocker in every aisle (at ``xs``): a start clear of them is free whatever the
    blocking pattern (the any-start scenes and the ``anystart`` split draw from it)."""
    return Scenario("spatial", Pose2D(0.0, 0.0, 0.0), blockers=spatial_blockers(fp.AISLE_NAMES, xs)).obstacles()


def pattern_name(pattern) -> str:
    return "+".join(pattern) if pattern else "none"


# --- any start pose (issue 36: the paper's fixed starts are a limitation, not a rule) ----------------
START_KINDS = ("free", "shelf_end", "wall")
START_CLEARANCE = fp.ROBOT_RADIUS + 0.1  # m, robot centre to the nearest obstacle: the disc 10 cm clear
NEAR_M = 0.5  # m, "near": the robot's disc within this of a shelf end or a wall


def start_kind_ok(x: float, y: float, obstacles: geo.Obstacles, kind: str) -> bool:
    """Whether (x, y) is a start of ``kind``: ``free`` anywhere clear, ``shelf_end`` beside the short
    end of a shelf, ``wall`` beside the hall's wall, each with the disc within ``NEAR_M`` of it."""
    if float(obstacles.distance(x, y)) < START_CLEARANCE:
        return False
    near = fp.ROBOT_RADIUS + NEAR_M
    if kind == "free":
        return True
    if kind == "wall":
        return float(geo.wall_distance(x, y)) <= near
    if kind == "shelf_end":
        return any(
            r.y0 <= y <= r.y1 and (r.x0 - near <= x < r.x0 or r.x1 < x <= r.x1 + near) for r in fp.SHELVES.values()
        )
    raise ValueError(f"unknown start kind {kind!r} ({', '.join(START_KINDS)})")


def any_start(
    rng: np.random.Generator, obstacles: geo.Obstacles, kind: str = "free", toward: tuple[float, float] | None = None
) -> Pose2D:
    """A start of ``kind`` on the free floor (rejection sampling, uniform over the allowed area) and a
    heading uniform in every direction, or, given ``toward`` (x, y), facing away from it (within 30 deg)."""
    m = START_CLEARANCE
    for _ in range(100_000):
        x = float(rng.uniform(fp.X_MIN + m, fp.X_MAX - m))
        y = float(rng.uniform(fp.Y_MIN + m, fp.Y_MAX - m))
        if start_kind_ok(x, y, obstacles, kind):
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


def _test_scenes() -> list[tuple[PlacedObject, ...]]:
    """The objects of the 13 semantic test scenes (the ``test`` split; ``phrasing`` and ``anystart`` reuse them)."""
    return [semantic_scene(rng_for(TEST_SEED, i, stream=7)) for i in range(N_SEMANTIC_TEST_SCENES)]


def _word_split(words_of: dict[str, tuple[str, ...]], tag: str, reps: int, stream: int) -> list[Scenario]:
    """Each word as "move toward the {word}", ``reps`` rollouts with the named object in each aisle."""
    out = []
    j = 0
    for kind, words in words_of.items():
        for word in words:
            for aisle in fp.AISLE_NAMES:
                for rep in range(reps):
                    rng = rng_for(TEST_SEED, j, stream=stream)
                    j += 1
                    # Draw assignments until the named object stands in this aisle.
                    while True:
                        objs = semantic_scene(rng)
                        if fp.aisle_at(*next((o.x, o.y) for o in objs if o.kind == kind)) == aisle:
                            break
                    slug = word.replace(" ", "_").replace("'", "")
                    sc = semantic_scenarios(
                        objs, f"semantic-{tag}-{slug}-{aisle}-{rep}", TEST_SEED, {kind: f"move toward the {word}"}
                    )
                    out.append(next(s for s in sc if s.target == kind))
    return out


def semantic_testset(split: str = "test") -> list[Scenario]:
    """``test``: 13 scenes x 4; ``ood``: 34 held-out scenes x 4; ``synonyms``: 8 words x 12 (3 per aisle);
    ``synonyms-blind``: 24 words x 4 (one per aisle); ``anystart``: 48 starts anywhere (``anystart_scenarios``);
    ``phrasing`` / ``phrasing-blind``: 16 / 24 held-out phrasings x 12 (three test scenes' 4 targets)."""
    if split == "test":
        out = []
        for i, objs in enumerate(_test_scenes()):
            out += semantic_scenarios(objs, f"semantic-test-{i:03d}", TEST_SEED)
        return out
    if split == "ood":
        out = []
        for i in range(N_SEMANTIC_OOD_SCENES):
            objs = semantic_scene(rng_for(TEST_SEED, i, stream=8), ood="held_out")
            out += semantic_scenarios(objs, f"semantic-ood-{i:03d}", TEST_SEED)
        return out
    if split == "synonyms":
        return _word_split(SYNONYMS, "syn", reps=3, stream=9)
    if split == "synonyms-blind":
        return _word_split(BLIND_SYNONYMS, "synblind", reps=1, stream=12)
    if split in PHRASING_SPLITS:
        # Phrasing p: the 4 scenarios of test scenes 3p, 3p+1, 3p+2 (mod 13), 12 rollouts, 3 per object.
        scenes = _test_scenes()
        out = []
        for p, template in enumerate(PHRASING_SPLITS[split]):
            for j in range(3):
                i = (3 * p + j) % N_SEMANTIC_TEST_SCENES
                objs = scenes[i]
                instr = {o.kind: phrase(template, geo.OBJECT_NAMES[o.kind]) for o in objs}
                out += semantic_scenarios(objs, f"semantic-{split}-p{p:02d}-{i:03d}", TEST_SEED, instr)
        return out
    if split == "anystart":
        return [sc for sc, _ in anystart_scenarios("semantic")]
    raise ValueError(
        f"unknown semantic split {split!r} (test, ood, synonyms, synonyms-blind, {', '.join(PHRASING_SPLITS)}, anystart)"
    )


def spatial_testset(split: str = "test") -> list[Scenario]:
    """``test``: the 72 systematic scenarios (8 blocking patterns x 3 starts x 3 goals);
    ``ood``: the 18 of them whose pattern the OOD split holds out of training."""
    if split == "anystart":
        return [sc for sc, _ in anystart_scenarios("spatial")]
    if split not in ("test", "ood"):
        raise ValueError(f"unknown spatial split {split!r} (test, ood, anystart)")
    west, east = fp.OPEN_AREAS["west"], fp.OPEN_AREAS["east"]
    sx, gx = west.center[0], east.center[0]
    xs = {a: round(float(np.mean(blocker_x_range(a))), 3) for a in fp.AISLE_NAMES}
    out = []
    for pattern in PATTERNS[1:]:
        if split == "ood" and pattern not in OOD_SPATIAL_PATTERNS:
            continue
        for si, sy in enumerate(SPATIAL_TEST_STARTS_Y):
            for gi, gy in enumerate(SPATIAL_TEST_GOALS_Y):
                name = f"spatial-{split}-{pattern_name(pattern)}-s{si}-g{gi}"
                out.append(spatial_scenario(Pose2D(sx, sy, 0.0), Pose2D(gx, gy, 0.0), pattern, xs, name, TEST_SEED))
    return out


N_ANYSTART = 48  # scenarios per task


def anystart_scenarios(task: str) -> list[tuple[Scenario, str]]:
    """The ``anystart`` split with each scenario's start kind: 48 scenarios whose starts cycle through
    ``START_KINDS`` (a third beside a shelf end, a third beside a wall), every other one facing away from
    its goal (the target object or the goal pose), the rest in any heading. Semantic: the test scenes'
    objects, one scenario per (scene, target); spatial: the test set's 8 blocking patterns x 6, goals in
    the east end area as in the test set."""
    out = []
    if task == "semantic":
        scenes = _test_scenes()
        for j in range(N_ANYSTART):
            objs = scenes[j // 4 % N_SEMANTIC_TEST_SCENES]
            base = semantic_scenarios(objs, f"semantic-anystart-{j:03d}", TEST_SEED)[j % 4]
            target = next(o for o in objs if o.kind == base.target)
            kind = START_KINDS[j % 3]
            rng = rng_for(TEST_SEED, j, stream=10)
            start = any_start(rng, base.obstacles(), kind, (target.x, target.y) if j % 2 == 0 else None)
            out.append((base.with_start(start), kind))
        return out
    if task == "spatial":
        east = fp.OPEN_AREAS["east"]
        xs = {a: round(float(np.mean(blocker_x_range(a))), 3) for a in fp.AISLE_NAMES}
        every = every_blocker_obstacles(xs)
        for j in range(N_ANYSTART):
            pattern = PATTERNS[1 + j % 8]
            goal = Pose2D(east.center[0], SPATIAL_TEST_GOALS_Y[j // 8 % 3], 0.0)
            kind = START_KINDS[j % 3]
            rng = rng_for(TEST_SEED, j, stream=11)
            # clear of every aisle's blocker, so the start is free whatever the pattern
            start = any_start(rng, every, kind, (goal.x, goal.y) if j % 2 == 0 else None)
            name = f"spatial-anystart-{j:03d}-{pattern_name(pattern)}"
            out.append((spatial_scenario(start, goal, pattern, xs, name, TEST_SEED), kind))
        return out
    raise ValueError(f"unknown task {task!r}")


def testset(task: str, split: str = "test") -> list[Scenario]:
    if task == "semantic":
        return semantic_testset(split)
    if task == "spatial":
        return spatial_testset(split)
    raise ValueError(f"unknown task {task!r}")

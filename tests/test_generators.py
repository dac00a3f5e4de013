"""Scenario generators, test sets and OOD splits (paper §IV-B/C)."""

import pytest

from infravla import floorplan as fp
from infravla.tasks import generators as gen
from infravla.tasks.scenario import Scenario


def test_semantic_scene_matches_the_paper():
    for i in range(30):
        scs = gen.sample_semantic(7, i)
        assert [s.target for s in scs] == [o.kind for o in scs[0].objects]
        assert {s.start for s in scs} == {scs[0].start}
        assert (scs[0].start.x, scs[0].start.y, scs[0].start.yaw) == fp.SEMANTIC_START  # middle area, facing east
        aisles = [fp.aisle_at(o.x, o.y) for o in scs[0].objects]
        assert sorted(aisles) == sorted(fp.AISLE_NAMES)  # one object per aisle
        for o, a in zip(scs[0].objects, aisles):
            lo, hi = fp.aisle_outer_half(a)
            x0, _, x1, _ = o.shape().bounds()
            assert lo <= x0 and x1 <= hi  # the whole object in the outer half
        for s in scs:
            assert s.instruction == f"move toward the {s.target.replace('_', ' ')}"
            Scenario.from_dict(s.to_dict())


def test_generators_are_deterministic():
    assert gen.sample_semantic(3, 5) == gen.sample_semantic(3, 5)
    assert gen.sample_semantic(3, 5) != gen.sample_semantic(3, 6)
    assert gen.spatial_scene(gen.rng_for(1, 2)) == gen.spatial_scene(gen.rng_for(1, 2))


def test_spatial_patterns_and_blocker_placement():
    assert len(gen.PATTERNS) == 9
    for p in gen.PATTERNS:  # never both aisles of a row: the goal stays reachable
        assert not any(set(row) <= set(p) for row in fp.ROWS.values())
    for i in range(30):
        start, goal, xs = gen.spatial_scene(gen.rng_for(0, i))
        assert fp.OPEN_AREAS["west"].contains(start.x, start.y) and fp.OPEN_AREAS["east"].contains(goal.x, goal.y)
        sc = gen.spatial_scenario(start, goal, ("WN", "ES"), xs, "t")
        Scenario.from_dict(sc.to_dict())
        for b in sc.blockers:
            lo, hi = fp.aisle_far_third(b.aisle)
            for sh in b.shapes():
                x0, _, x1, _ = sh.bounds()
                assert lo - 1e-9 <= x0 and x1 <= hi + 1e-9


def test_fixed_test_sets_and_ood_splits():
    sem = gen.testset("semantic", "test")
    assert len(sem) == 13 * 4
    assert gen.testset("semantic", "test") == sem  # fixed
    ood = gen.testset("semantic", "ood")
    assert len(ood) == 34 * 4
    for s in ood:
        fk = next(o for o in s.objects if o.kind == "forklift")
        assert fp.aisle_at(fk.x, fk.y) == gen.OOD_SEMANTIC_FORKLIFT_AISLE
    syn = gen.testset("semantic", "synonyms")
    assert len(syn) == 8 * 12
    words = {s.instruction for s in syn}
    assert "move toward the lift truck" in words and "move toward the witch's hat" in words and len(words) == 8
    spa = gen.testset("spatial", "test")
    assert len(spa) == 72 and len({s.blocked_aisles for s in spa}) == 8
    spa_ood = gen.testset("spatial", "ood")
    assert len(spa_ood) == 18 and {s.blocked_aisles for s in spa_ood} == {
        tuple(sorted(p)) for p in gen.OOD_SPATIAL_PATTERNS
    }
    with pytest.raises(ValueError):
        gen.testset("spatial", "synonyms")


def test_semantic_training_holdout_never_puts_the_forklift_in_the_held_out_aisle():
    assert len(gen.semantic_assignments("train")) == 18 and len(gen.semantic_assignments("held_out")) == 6
    for i in range(40):
        objs = gen.sample_semantic(11, i, ood="train")[0].objects
        fk = next(o for o in objs if o.kind == "forklift")
        assert fp.aisle_at(fk.x, fk.y) != gen.OOD_SEMANTIC_FORKLIFT_AISLE


def test_test_scenes_repeat_no_training_scene():
    test_objs = {s.objects for s in gen.testset("semantic", "test")}
    for i in range(200):
        assert gen.sample_semantic(0, i)[0].objects not in test_objs


@pytest.mark.parametrize("task", ["semantic", "spatial"])
def test_anystart_split_has_starts_beside_shelf_ends_and_walls_and_facing_away(task):
    import math

    from infravla import floorplan as fp
    from infravla import geometry as geo
    from infravla.supervisor.planner import plan
    from infravla.tasks import generators as gen
    from infravla.tasks.scenario import Scenario

    pairs = gen.anystart_scenarios(task)
    scs = [sc for sc, _ in pairs]
    assert len(scs) >= 48 and len({sc.name for sc in scs}) == len(scs)
    assert scs == gen.testset(task, "anystart") == [sc for sc, _ in gen.anystart_scenarios(task)]  # seeded
    near = fp.ROBOT_RADIUS + gen.NEAR_M
    away = 0
    for sc, kind in pairs:
        Scenario.from_dict(sc.to_dict())  # a valid scenario: the start is on the floor and free
        s = sc.start
        assert float(sc.obstacles().distance(s.x, s.y)) >= gen.START_CLEARANCE
        if kind == "wall":
            assert float(geo.wall_distance(s.x, s.y)) <= near
        if kind == "shelf_end":  # beside a shelf's short end, within its y span
            assert any(
                r.y0 <= s.y <= r.y1 and min(abs(s.x - r.x0), abs(s.x - r.x1)) <= near for r in fp.SHELVES.values()
            )
        goal = (
            next((o.x, o.y) for o in sc.objects if o.kind == sc.target)
            if task == "semantic"
            else (sc.goal.x, sc.goal.y)
        )
        away += gen.facing_away(s, goal)
        assert plan(sc).path is not None
    kinds = [k for _, k in pairs]
    assert kinds.count("shelf_end") >= 16 and kinds.count("wall") >= 16
    assert away >= 24
    # not the generators' own starts: most lie outside the area the task's training starts come from
    if task == "spatial":
        west = fp.OPEN_AREAS["west"]
        assert sum(not west.contains(s.start.x, s.start.y) for s in scs) >= 24
    else:
        assert sum(math.hypot(s.start.x, s.start.y) > 1.0 for s in scs) >= 40

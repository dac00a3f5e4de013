"""Closed-loop execution: 5th waypoint -> inverse unicycle -> clipped (v, w); metrics."""

import math

import numpy as np
import pytest
from conftest import TINY_SIM

from infravla import floorplan as fp
from infravla.eval.rollout import (
    START_JITTER_M,
    PlanFollower,
    jittered,
    metrics,
    repeated_metrics,
    rollout,
    waypoint_to_command,
)
from infravla.sim.env import WarehouseEnv
from infravla.tasks import generators as gen


def test_inverse_unicycle():
    T = 5 / 3
    assert waypoint_to_command(T * 0.6, 0.0, T) == pytest.approx((0.6, 0.0))
    # A quarter circle of radius 1 to the left: arc length pi/2, turn rate v / r.
    v, w = waypoint_to_command(1.0, 1.0, T)
    assert v == pytest.approx(math.pi / 2 / T) and w == pytest.approx(v)
    v, w = waypoint_to_command(-1.0, -0.5, T)  # behind and to the right: turn right on the spot
    assert v == 0.0 and w == -fp.ROBOT_MAX_TURN_RATE
    v, w = waypoint_to_command(10.0, 0.0, T)
    assert v == fp.ROBOT_MAX_SPEED  # clipped


@pytest.mark.parametrize(
    "task,scenarios",
    [
        ("semantic", lambda: [s for s in gen.testset("semantic", "test")[:8]]),
        ("spatial", lambda: gen.testset("spatial", "test")[::24]),
    ],
)
def test_a_perfect_waypoint_policy_succeeds_closed_loop(task, scenarios):
    env = WarehouseEnv(task, TINY_SIM, max_steps=250)
    recs = [rollout(env, sc, PlanFollower(sc)) for sc in scenarios()]
    env.close()
    m = metrics(recs)
    assert m["sr"] == 1.0 and m["collisions"] == 0, [r.to_dict()["scenario"] for r in recs if not r.success]
    assert m["clearance_m"] > fp.ROBOT_RADIUS
    if task == "spatial":
        assert m["route_share"] == 1.0
    else:
        assert m["decision_share"] == 1.0
    d = recs[0].to_dict()
    assert len(d["poses"]) == d["steps"] + 1 and np.array(d["predictions"]).shape[1:] == (8, 4)


def test_a_policy_that_stands_still_fails():
    env = WarehouseEnv("semantic", TINY_SIM, max_steps=5)
    sc = gen.testset("semantic", "test")[0]
    r = rollout(env, sc, lambda obs: np.zeros((8, 4)))
    env.close()
    assert not r.success and r.steps == 5 and metrics([r])["sr"] == 0.0
    # Standing at the start (the hall's centre, facing east) is on no object's side of the hall.
    assert metrics([r])["decision_share"] == 0.0


def test_repeats_jitter_the_start_by_a_seeded_millimetre():
    sc = gen.testset("semantic", "test")[0]
    assert jittered(sc, 0) is sc
    a, b = jittered(sc, 1), jittered(sc, 2)
    assert a == jittered(sc, 1) and a.start != b.start and a.name == sc.name and a.objects == sc.objects
    assert 0 < math.hypot(a.start.x - sc.start.x, a.start.y - sc.start.y) <= math.sqrt(2) * START_JITTER_M


def test_repeated_metrics_give_each_pass_and_the_spread():
    env = WarehouseEnv("semantic", TINY_SIM, max_steps=3)
    scs = gen.testset("semantic", "test")[:2]
    recs = [rollout(env, jittered(sc, r), PlanFollower(sc)) for r in range(2) for sc in scs]
    env.close()
    recs[0].success, recs[1].success, recs[2].success, recs[3].success = True, True, True, False
    m = repeated_metrics(recs, 2)
    assert m["rollouts"] == 4 and m["sr"] == 0.75 and m["sr_per_repeat"] == [1.0, 0.5]
    assert m["sr_std"] == pytest.approx(0.3536, abs=1e-4) and m["repeats"] == 2
    assert "sr_per_repeat" not in repeated_metrics(recs, 1)


def test_describe_instruction_says_what_a_grounding_policy_is_told():
    from infravla.eval.outcome import describe_instruction

    voc = ("move toward the barrel", "move toward the box", "move toward the forklift", "move toward the traffic cone")
    line, other = describe_instruction("Could you head over to the BOX, please?", voc, "box")
    assert "hears it as “move toward the box”" in line and not other
    assert describe_instruction("move toward the box", voc, "box") == (
        "the policy was trained on this instruction: “move toward the box”",
        False,
    )
    assert describe_instruction("go to the barrel", voc, "box")[1]  # another object than the target
    assert describe_instruction("  ", voc, "box")[1]

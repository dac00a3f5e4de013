"""The Gymnasium environment."""

import numpy as np
import pytest
from conftest import TINY_SIM
from gymnasium.utils.env_checker import check_env

from infravla import floorplan as fp
from infravla.sim.env import WarehouseEnv
from infravla.tasks import generators as gen


@pytest.fixture(scope="module")
def env():
    e = WarehouseEnv("spatial", TINY_SIM)
    yield e
    e.close()


def test_passes_gymnasium_checker(env):
    with pytest.warns(UserWarning):  # the checker recommends a normalised action space; (v, w) keep units
        check_env(env, skip_render_check=True)


def test_reset_with_scenario_and_observation(env):
    sc = gen.testset("spatial", "test")[0]
    obs, info = env.reset(seed=0, options={"scenario": sc.to_dict()})
    assert obs["cctv"].shape == (4, TINY_SIM.cctv_size, TINY_SIM.cctv_size, 3)
    assert obs["onboard"].shape == (TINY_SIM.onboard_size, TINY_SIM.onboard_size, 3)
    np.testing.assert_allclose(obs["pose"], sc.start.as_array(), atol=1e-6)
    np.testing.assert_allclose(obs["goal"], sc.goal.as_array(), atol=1e-6)
    assert not info["collision"] and not info["success"]


def test_step_integrates_ten_substeps_and_clips_speed(env):
    sc = gen.testset("spatial", "test")[0]
    env.reset(options={"scenario": sc})
    obs, _, term, trunc, info = env.step(np.array([5.0, 0.0]))  # clipped to 1 m/s
    moved = np.hypot(obs["pose"][0] - sc.start.x, obs["pose"][1] - sc.start.y)
    assert moved == pytest.approx(fp.ROBOT_MAX_SPEED / fp.DECISION_HZ, abs=1e-5)


def test_collision_stops_and_terminates(env):
    sc = gen.testset("spatial", "test")[3]
    assert sc.start.y == 0.0 and sc.start.yaw == 0.0  # facing the end of the W-centre shelf
    env.reset(options={"scenario": sc})
    for _ in range(20):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0]))
        if term:
            break
    assert info["collision"] and term and r == 0.0
    assert fp.ROBOT_RADIUS <= info["clearance_m"] < fp.ROBOT_RADIUS + fp.ROBOT_MAX_SPEED / fp.CONTROL_HZ


def test_semantic_success_and_hidden_goal():
    env = WarehouseEnv("semantic", TINY_SIM)
    sc = gen.sample_semantic(0, 0)[0]
    obs, _ = env.reset(options={"scenario": sc})
    assert obs["instruction"] == sc.instruction and not obs["goal"].any()  # no goal pose leaks
    from infravla.data.demos import run_supervisor

    d = run_supervisor(sc)
    env.reset(options={"scenario": sc})
    done = False
    for v, w in d.commands:  # replaying the supervisor's mean commands reaches the target
        _, r, term, trunc, info = env.step([v, w])
        if term:
            done = True
            break
    assert done and info["success"] and r == 1.0
    with pytest.raises(ValueError):
        env.reset(options={"scenario": gen.testset("spatial", "test")[0]})
    env.close()

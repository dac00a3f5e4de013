"""The A* supervisor: never through an inflated obstacle, every demonstration ends inside the success radius."""

import numpy as np
import pytest

from infravla import floorplan as fp
from infravla.data.datagen import DatagenConfig, sample_scenario, scene_scenarios, scene_variety
from infravla.data.demos import run_supervisor, waypoint_labels
from infravla.supervisor.planner import INFLATION, Grid, plan, route_aisles
from infravla.tasks import generators as gen
from infravla.tasks.goals import SEMANTIC_APPROACH, SUCCESS_RADIUS, goal_distance


def _check_plan(sc):
    obstacles = sc.obstacles()
    pl = plan(sc)
    grid = Grid.build(obstacles)
    # Every A* cell is outside the inflated obstacles ...
    for x, y in pl.cells[1:]:
        assert obstacles.distance(x, y) >= INFLATION - 1e-9
    # ... and so is the smoothed path (to within the 2.5 cm the smoother may use), beyond the first metre.
    clear = obstacles.distance(pl.path[20:, 0], pl.path[20:, 1])
    assert clear.min() >= INFLATION - 0.025 - 1e-9
    assert grid.blocked.sum() > 0
    return pl


@pytest.mark.parametrize("index", range(3))
def test_semantic_demos_reach_every_object_including_the_forklift(index):
    for sc in gen.sample_semantic(21, index):
        _check_plan(sc)
        d = run_supervisor(sc)
        assert d.success and not d.collision, d.summary()
        assert goal_distance(sc, *d.poses[-1, :2]) <= SEMANTIC_APPROACH + 0.1 < SUCCESS_RADIUS
        assert d.min_clearance > fp.ROBOT_RADIUS
        assert d.aisles == [fp.aisle_at(*next((o.x, o.y) for o in sc.objects if o.kind == sc.target))]


def test_semantic_demos_of_the_test_set_all_succeed():
    for sc in gen.testset("semantic", "test")[:16]:
        d = run_supervisor(sc)
        assert d.success, d.summary()


@pytest.mark.parametrize("index", range(3))
def test_spatial_pair_has_different_routes_and_succeeds(index):
    scs, plans, pairs = scene_scenarios(DatagenConfig("spatial", 10, seed=4), index)
    assert pairs == [(0, 1)]
    assert scs[0].start == scs[1].start and scs[0].goal == scs[1].goal
    assert route_aisles(plans[0].path) != route_aisles(plans[1].path)
    for sc, pl in zip(scs, plans):
        _check_plan(sc)
        d = run_supervisor(sc, plan=pl)
        assert d.success and not d.collision, d.summary()
        assert d.min_clearance > fp.ROBOT_RADIUS
        assert not set(d.aisles) & set(sc.blocked_aisles)


def test_spatial_scene_with_more_routes_extends_the_paper_pair():
    """``spatial_routes=3``: the paper's pair plus one more route, all pairs counterfactual; three of the
    four routes always include both west aisles, so every scene contrasts the end-start decision."""
    paper = DatagenConfig("spatial", 10, seed=4)
    more = DatagenConfig("spatial", 10, seed=4, spatial_routes=3)
    assert more.to_meta()["spatial_routes"] == 3
    for index in range(3):
        scs2, _, _ = scene_scenarios(paper, index)
        scs, plans, pairs = scene_scenarios(more, index)
        assert [s.name for s in scs[:2]] == [s.name for s in scs2]
        assert pairs == [(0, 1), (0, 2), (1, 2)]
        routes = [tuple(route_aisles(p.path)) for p in plans]
        assert len(set(routes)) == 3 and {r[0] for r in routes} == {"WN", "WS"}
    with pytest.raises(ValueError, match="spatial_routes"):
        DatagenConfig("spatial", 10, spatial_routes=5)
    with pytest.raises(ValueError, match="spatial-task"):
        DatagenConfig("semantic", 10, spatial_routes=3)


def test_demo_speed_limit_and_recording_rate():
    sc = gen.testset("spatial", "test")[0]
    d = run_supervisor(sc)
    step = np.hypot(*np.diff(d.poses[:, :2], axis=0).T)
    assert step.max() <= fp.ROBOT_MAX_SPEED / fp.DECISION_HZ + 1e-6
    sub = np.hypot(*np.diff(d.trace[:, :2], axis=0).T)
    assert sub.max() <= fp.ROBOT_MAX_SPEED / fp.CONTROL_HZ + 1e-6
    assert step.mean() > 0.8 / fp.DECISION_HZ  # it cruises near the top speed


def test_waypoint_labels_in_robot_frame():
    # A robot driving north (yaw = pi/2) 1 m per frame: every label lies straight ahead (+x), heading 0.
    poses = np.array([[0.0, float(t), np.pi / 2] for t in range(12)])
    wp = waypoint_labels(poses, 8)
    assert wp.shape == (12, 8, 4)
    np.testing.assert_allclose(wp[0, :, 0], np.arange(1, 9), atol=1e-6)
    np.testing.assert_allclose(wp[0, :, 1], 0, atol=1e-6)
    np.testing.assert_allclose(wp[0, :, 2:], [[1, 0]] * 8, atol=1e-6)
    # Past the end the last pose repeats.
    np.testing.assert_allclose(wp[10, :, 0], [1] + [1] * 7, atol=1e-6)
    # A left turn shows as positive y and positive sin.
    turn = np.array([[0, 0, 0], [1, 0.1, 0.2], [2, 0.4, 0.4]], dtype=float)
    w = waypoint_labels(turn, 2)
    assert w[0, 0, 1] > 0 and w[0, 0, 3] > 0


def test_undisturbed_supervisor_labels_are_the_recorded_futures():
    # The relabelling that disturbed demonstrations use must reduce to the plain labels without disturbance.
    for sc in gen.sample_semantic(4, 0)[:2] + [sample_scenario("spatial", 4, 0)]:
        plain = run_supervisor(sc)
        zero = run_supervisor(sc, disturbance=np.zeros(2000))
        np.testing.assert_array_equal(zero.poses, plain.poses)
        np.testing.assert_allclose(zero.labels, waypoint_labels(plain.poses), atol=1e-6)


def test_disturbed_demonstrations_stay_clear_and_label_the_correction():
    cfg = DatagenConfig("semantic", 10, seed=3, start_jitter_m=0.3, start_jitter_deg=20, disturbance=0.5)
    for i in range(3):
        scs, plans, _ = scene_scenarios(cfg, i)
        _, dist = scene_variety(cfg, i)
        for sc, pl in zip(scs, plans):
            d = run_supervisor(sc, plan=pl, disturbance=dist)
            assert d.success and not d.collision and d.min_clearance > fp.ROBOT_RADIUS
            plain = run_supervisor(sc, plan=pl)
            # The disturbance moves the robot off the undisturbed drive ...
            n = min(d.steps, plain.steps)
            assert np.hypot(*(d.poses[:n, :2] - plain.poses[:n, :2]).T).max() > 0.1
            # ... and the labels are not the disturbed futures but the supervisor's from each state:
            # the first frame's label is exactly the undisturbed demonstration's first label.
            np.testing.assert_allclose(d.labels[0], waypoint_labels(plain.poses)[0], atol=1e-6)
            assert np.abs(d.labels - waypoint_labels(d.poses)).max() > 0.05

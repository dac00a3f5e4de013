"""The floor plan, cameras and robot limits against the paper's numbers (§IV-A)."""

import math

import pytest

from infravla import floorplan as fp
from infravla import geometry as geo


def test_hall_dimensions():
    assert fp.FLOOR.size == pytest.approx((50.8, 14.1))
    assert len(fp.OPEN_AREAS) == 3
    for r in fp.OPEN_AREAS.values():
        assert r.size[0] == pytest.approx((50.8 - 2 * 16.2) / 3)


def test_four_aisles_of_paper_size_between_two_rows_of_three_shelves():
    assert sorted(fp.AISLES) == ["EN", "ES", "WN", "WS"]
    for r in fp.AISLES.values():
        assert r.size == pytest.approx((16.2, 3.9))
    assert len(fp.SHELVES) == 6
    for name, r in fp.SHELVES.items():
        assert r.size == pytest.approx((16.2, 2.1))
    # Shelves and aisles tile each row's width exactly.
    for row in ("W", "E"):
        widths = [r.size[1] for n, r in fp.SHELVES.items() if n.startswith(row)] + [
            fp.AISLES[a].size[1] for a in fp.ROWS[row]
        ]
        assert sum(widths) == pytest.approx(14.1)


def test_aisles_are_free_and_shelves_are_obstacles():
    obs = geo.Obstacles()
    for r in fp.AISLES.values():
        cx, cy = r.center
        assert obs.distance(cx, cy) == pytest.approx(1.95)
    for r in fp.SHELVES.values():
        assert obs.distance(*r.center) == 0.0


def test_ceiling_cameras_in_the_corners_at_paper_height():
    cams = fp.ceiling_cameras()
    assert [c.name for c in cams] == ["NW", "NE", "SW", "SE"]
    corners = {(math.copysign(1, c.eye[0]), math.copysign(1, c.eye[1])) for c in cams}
    assert corners == {(-1, 1), (1, 1), (-1, -1), (1, -1)}
    for c in cams:
        assert c.eye[2] == pytest.approx(7.89)
        assert abs(c.eye[0]) > fp.X_MAX - 0.5 and abs(c.eye[1]) > fp.Y_MAX - 0.5
        assert 0 < c.pitch_deg < 90


def test_robot_limits_and_rates():
    assert fp.ROBOT_MAX_SPEED == 1.0
    assert fp.CONTROL_HZ == 30 and fp.DECISION_HZ == 3 and fp.SUBSTEPS == 10


def test_outer_half_and_far_third():
    assert fp.aisle_outer_half("WN") == pytest.approx((fp.AISLES["WN"].x0, fp.AISLES["WN"].x0 + 8.1))
    assert fp.aisle_outer_half("ES") == pytest.approx((fp.AISLES["ES"].x1 - 8.1, fp.AISLES["ES"].x1))
    lo, hi = fp.aisle_far_third("WS")
    assert hi == pytest.approx(fp.AISLES["WS"].x1) and hi - lo == pytest.approx(5.4)

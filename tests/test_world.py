"""The pybullet world: the two-pass ceiling render is exact; what the cameras see."""

import numpy as np

from infravla import floorplan as fp
from infravla.tasks import generators as gen


def test_cached_ceiling_render_equals_a_full_render(world):
    world.load(gen.testset("spatial", "test")[30])
    for pose in [(-10.0, 3.0, 0.3), (15.0, -3.0, 2.0), (0.0, 0.0, -1.0), (-22.0, -4.0, 1.0)]:
        world.set_robot_pose(*pose)
        a, sa = world.render_cctv(segmentation=True)
        b, sb = world.render_cctv_full(segmentation=True)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(sa, sb)


def test_the_robot_appears_in_the_ceiling_view_of_its_aisle(world):
    world.load(gen.sample_semantic(0, 0)[0])
    world.set_robot_pose(-12.0, 3.0, 0.0)  # in WN
    _, seg = world.render_cctv(segmentation=True)
    px = (seg == world.robot).sum(axis=(1, 2))
    assert px[fp.CAMERA_NAMES.index("NW")] >= 16


def test_target_hidden_on_board_and_visible_from_the_ceiling(world):
    for i in range(8):
        sc = gen.sample_semantic(5, i)[0]
        world.load(sc)
        _, seg = world.render_cctv(segmentation=True)
        _, oseg = world.render_onboard(segmentation=True)
        for o in sc.objects:
            uid = world.bodies_labelled(f"object:{o.kind}")[0]
            assert not (oseg == uid).any()
            assert (seg == uid).sum(axis=(1, 2)).max() >= 16


def test_blockers_hidden_on_board_at_start_and_visible_from_the_ceiling(world):
    for sc in gen.testset("spatial", "test")[::9]:
        world.load(sc)
        _, seg = world.render_cctv(segmentation=True)
        _, oseg = world.render_onboard(segmentation=True)
        for aisle in sc.blocked_aisles:
            uids = world.bodies_labelled(f"blocker:{aisle}")
            assert not np.isin(oseg, uids).any()
            assert np.isin(seg, uids).sum(axis=(1, 2)).max() >= 16


def test_images_have_configured_shapes(world):
    world.load(gen.sample_semantic(0, 1)[0])
    c = world.config
    assert world.render_cctv().shape == (4, c.cctv_size, c.cctv_size, 3)
    assert world.render_onboard().shape == (c.onboard_size, c.onboard_size, 3)

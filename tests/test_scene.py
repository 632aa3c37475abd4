"""TabletopScene + EEController: images match the camera matrices, the arm tracks targets, pushing moves objects."""
import numpy as np
import pytest

from blockrl.envs.attributes import ObjectSpec
from blockrl.envs.cameras import HemisphereSampler, fixed_camera, project
from blockrl.envs.controller import EEController
from blockrl.envs.scene import BACKGROUND, ROBOT, TabletopScene

SPECS = [ObjectSpec("cube", "large", "red"), ObjectSpec("cone", "large", "blue"), ObjectSpec("cylinder", "small", "green")]
XY = np.array([[0.10, 0.15], [-0.10, -0.14], [0.12, -0.10]])


@pytest.fixture(scope="module")
def scene():
    s = TabletopScene(3, image_size=96)
    s.set_objects(SPECS)
    s.set_object_poses(XY)
    s.park_robot()
    yield s
    s.close()


def _cameras():
    return [fixed_camera(n) for n in ("front", "left", "right")] + HemisphereSampler(
        elevation=(30.0, 60.0), radius=(0.9, 1.1)).sample(np.random.default_rng(3), 5)


@pytest.mark.parametrize("hw", [(96, 96), (72, 96)])
def test_object_centres_project_onto_their_segmentation_id(scene, hw):
    cams = _cameras()
    h, w = hw
    rgb, seg = scene.render(cams, height=h, width=w)
    assert rgb.shape == (len(cams), h, w, 3) and rgb.dtype == np.uint8
    assert seg.shape == (len(cams), h, w) and seg.dtype == np.uint8
    ext, K = scene.camera_matrices(cams, h, w)
    assert ext.shape == (len(cams), 4, 4) and K.shape == (len(cams), 3, 3) and ext.dtype == np.float32
    centres = scene.object_positions()
    for v in range(len(cams)):
        uv, depth = project(centres, ext[v].astype(np.float64), K[v].astype(np.float64))
        assert (depth > 0).all()
        for i, (u, vv) in enumerate(uv):
            col, row = int(np.floor(u)), int(np.floor(vv))
            assert 0 <= row < h and 0 <= col < w, (v, i, u, vv)
            assert seg[v, row, col] == 2 + i, (cams[v].name, i, seg[v, row - 1:row + 2, col - 1:col + 2])
        # the object colour is what is rendered there
        i = 0
        u, vv = uv[i]
        assert rgb[v, int(vv), int(u)].argmax() == 0  # red cube
    assert set(np.unique(seg)) <= {BACKGROUND, ROBOT, 2, 3, 4}
    assert (seg == BACKGROUND).mean() > 0.5


def test_robot_label_and_rendering_is_deterministic(scene):
    cams = [fixed_camera("front")]
    a, sa = scene.render(cams)
    b, sb = scene.render(cams)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)
    assert (sa == ROBOT).any()
    rgb_only, none = scene.render(cams, segmentation=False)
    assert none is None
    np.testing.assert_array_equal(rgb_only, a)


def test_set_objects_changes_shape_color_and_parks_unused():
    s = TabletopScene(2, image_size=32, with_robot=False)
    assert not s.has_gl_context
    s.set_objects([ObjectSpec("cylinder", "small", "yellow")])
    s.set_object_poses([[0.0, 0.0]])
    pos = s.object_positions()
    np.testing.assert_allclose(pos[0], [0.0, 0.0, 0.0175])
    assert pos[1, 2] < -1.0  # parked
    rgb, seg = s.render([fixed_camera("front")])
    assert s.has_gl_context
    assert set(np.unique(seg)) == {BACKGROUND, 2}  # no robot, the parked slot is invisible
    with pytest.raises(ValueError, match="allowed values"):
        s.set_objects([ObjectSpec("sphere", "small", "red")])
    with pytest.raises(ValueError, match="slots"):
        s.set_objects([ObjectSpec("cube", "small", "red")] * 3)
    with pytest.raises(ValueError, match="positions"):
        s.set_object_poses([[0.0, 0.0], [0.1, 0.1]])
    s.close()


def test_objects_rest_on_the_table():
    s = TabletopScene(3, image_size=32)
    s.set_objects(SPECS)
    s.set_object_poses(XY)
    before = s.object_positions()
    s.step(200)
    after = s.object_positions()
    np.testing.assert_allclose(after, before, atol=2e-3)  # resting, upright, at z = half extent
    s.close()


def test_ee_reaches_commanded_targets():
    s = TabletopScene(1, image_size=32)
    s.set_objects([ObjectSpec("cube", "small", "red")])
    s.set_object_poses([[0.15, 0.25]])
    c = EEController(s)
    c.reset_to([-0.2, 0.0, 0.03])
    np.testing.assert_allclose(s.ee_pos(), [-0.2, 0.0, 0.03], atol=2e-3)
    for target in ([0.0, 0.0, 0.03], [0.1, -0.2, 0.02], [-0.15, 0.2, 0.035], [0.05, 0.05, 0.025]):
        q0 = s.robot_qpos()
        c.move(target)
        c.move(target)
        np.testing.assert_allclose(s.ee_pos(), target, atol=5e-3)
        assert np.abs(s.robot_qpos() - q0).max() > 1e-3  # the joints moved it
    # out-of-workspace targets are clamped (z 2-3.5 cm above the table)
    reached = c.move([0.0, 0.0, 0.3])
    c.move(reached)
    assert reached[2] == pytest.approx(0.035)
    assert s.ee_pos()[2] == pytest.approx(0.035, abs=5e-3)
    s.close()


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.0, -1.0)])
def test_pushing_moves_the_object_in_the_push_direction(direction):
    s = TabletopScene(1, image_size=32)
    s.set_objects([ObjectSpec("cube", "large", "red")])
    s.set_object_poses([[0.0, 0.0]])
    d = np.array(direction)
    c = EEController(s)
    c.reset_to([*(-0.09 * d), 0.025])
    start = s.object_positions()[0, :2].copy()
    for _ in range(4):
        c.move(s.ee_pos() + np.array([*(0.05 * d), 0.0]))
    moved = s.object_positions()[0, :2] - start
    assert moved @ d > 0.05, moved
    assert abs(moved @ np.array([-d[1], d[0]])) < 0.5 * (moved @ d), moved
    s.close()

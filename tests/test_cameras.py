"""The camera convention: look_at/project agree with get_rays, intrinsics, MuJoCo axes, fixed and random cameras."""
import numpy as np
import pytest
import torch

from blockrl.data.rays import get_rays, image_rays
from blockrl.envs import cameras as C


def test_look_at_is_a_rotation_looking_at_the_target():
    eye, target = np.array([0.8, 0.3, 0.6]), np.array([0.0, 0.1, 0.0])
    pose = C.look_at(eye, target)
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    np.testing.assert_allclose(R[:, 2], fwd, atol=1e-12)
    assert R[2, 1] < 0  # image y (down) points down in the world for a camera above the table


def test_project_and_get_rays_round_trip():
    rng = np.random.default_rng(0)
    pose = C.look_at([1.0, -0.4, 0.7], [0.0, 0.0, 0.0])
    K = C.intrinsics(45.0, 48, 64)
    pts = rng.uniform(-0.2, 0.2, size=(50, 3))
    uv, depth = C.project(pts, pose, K)
    assert (depth > 0).all()
    origins, dirs = get_rays(torch.tensor(pose), torch.tensor(K), torch.tensor(uv))
    recon = origins.numpy() + dirs.numpy() * (np.linalg.norm(pts - pose[:3, 3], axis=1))[:, None]
    np.testing.assert_allclose(recon, pts, atol=1e-6)


def test_principal_ray_hits_the_target_and_pixel_centres():
    pose = C.look_at([0.9, 0.0, 0.9], [0.0, 0.0, 0.0])
    K = C.intrinsics(45.0, 4, 4)
    uv, _ = C.project(np.zeros((1, 3)), pose, K)
    np.testing.assert_allclose(uv[0], [2.0, 2.0], atol=1e-9)  # the image centre is the corner of 4 pixels
    o, d = image_rays(torch.tensor(pose), torch.tensor(K), 4, 4)
    assert o.shape == (16, 3) and d.shape == (16, 3)
    # the mean direction of the 4 central pixels is the optical axis
    central = d[[5, 6, 9, 10]].mean(0)
    central = central / central.norm()
    np.testing.assert_allclose(central.numpy(), pose[:3, 2], atol=1e-6)


def test_intrinsics_from_fovy():
    K = C.intrinsics(90.0, 64, 64)
    assert K[0, 0] == pytest.approx(32.0) and K[1, 1] == pytest.approx(32.0)
    assert K[0, 2] == 32.0 and K[1, 2] == 32.0


def test_mujoco_xyaxes_flips_y():
    pose = C.look_at([1.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    xy = C.mujoco_xyaxes(pose)
    np.testing.assert_allclose(xy[:3], pose[:3, 0])
    np.testing.assert_allclose(xy[3:], -pose[:3, 1])


def test_fixed_cameras_look_at_the_table():
    for name in ("front", "left", "right"):
        cam = C.fixed_camera(name)
        assert cam.name == name
        uv, depth = C.project(np.zeros((1, 3)), cam.extrinsics, C.intrinsics(cam.fovy, 64, 64))
        assert depth[0] > 0 and (0 <= uv[0]).all() and (uv[0] < 64).all()
    assert C.fixed_camera("left").position[1] > 0 > C.fixed_camera("right").position[1]
    with pytest.raises(ValueError, match="allowed values"):
        C.fixed_camera("top")


def test_hemisphere_sampler_front_hemisphere_and_determinism():
    sampler = C.HemisphereSampler(target=(0.0, 0.0, 0.0), elevation=(20.0, 60.0), radius=(0.9, 1.2))
    cams = sampler.sample(np.random.default_rng(1), 64)
    again = sampler.sample(np.random.default_rng(1), 64)
    for c, c2 in zip(cams, again):
        np.testing.assert_array_equal(c.extrinsics, c2.extrinsics)
        p = c.position
        r = np.linalg.norm(p)
        assert 0.9 - 1e-9 <= r <= 1.2 + 1e-9
        assert p[0] >= -1e-9  # azimuth in [-90, 90]: never behind the table centre
        el = np.degrees(np.arcsin(p[2] / r))
        assert 20.0 - 1e-6 <= el <= 60.0 + 1e-6
        np.testing.assert_allclose(c.extrinsics[:3, 2], -p / r, atol=1e-9)  # looks at the target
    with pytest.raises(ValueError, match="azimuth"):
        C.HemisphereSampler(azimuth=(-120.0, 90.0))


@pytest.mark.parametrize("name", sorted(C.FIXED_CAMERA_SPECS))
def test_fixed_cameras_see_the_whole_spawn_region_and_the_arm(name):
    """RL views must show every object and goal wherever the env spawns them, and the robot."""
    from pathlib import Path

    from omegaconf import OmegaConf

    import blockrl

    env_cfg = OmegaConf.load(Path(blockrl.__file__).parent / "conf" / "env" / "franka_push.yaml")
    (x0, x1), (y0, y1) = env_cfg.spawn_x, env_cfg.spawn_y
    cam = C.fixed_camera(name)
    K = C.intrinsics(cam.fovy, 64, 64)
    box = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (0.0, 0.06)])
    uv, depth = C.project(box, cam.extrinsics, K)
    assert (depth > 0).all() and ((uv >= 3) & (uv <= 61)).all(), uv
    uv, _ = C.project(np.array([[-0.45, 0.0, 0.25]]), cam.extrinsics, K)  # the arm's shoulder
    assert ((uv >= 0) & (uv <= 64)).all(), uv


def test_camera_ranges_agree_across_configs_and_defaults():
    """The hemisphere framing is written in four places (sampler, generators, dataset and env YAMLs); the RL
    `random:N` cameras must be the encoders' training views, and a YAML must mean what the code default means."""
    import inspect
    from pathlib import Path

    from omegaconf import OmegaConf

    import blockrl
    from blockrl.data.clevr3d import Clevr3DGenerator
    from blockrl.data.clevr_scene import sample_sphere_cameras
    from blockrl.data.franka3d import Franka3DGenerator

    def plain(v):
        return list(v) if isinstance(v, (tuple, list)) else v

    conf = Path(blockrl.__file__).parent / "conf"
    env = OmegaConf.to_container(OmegaConf.load(conf / "env" / "franka_push.yaml").camera_sampler)
    franka = OmegaConf.to_container(OmegaConf.load(conf / "dataset" / "franka3d.yaml"))
    clevr = OmegaConf.to_container(OmegaConf.load(conf / "dataset" / "clevr3d.yaml"))
    sampler = C.HemisphereSampler()
    fr_defaults = inspect.signature(Franka3DGenerator).parameters
    for key, field in (("target", "camera_target"), ("azimuth", "azimuth"), ("elevation", "elevation"),
                       ("radius", "radius"), ("fovy", "fovy")):
        want = plain(getattr(sampler, key))
        assert env[key] == want and franka[field] == want and plain(fr_defaults[field].default) == want, key
    cl_defaults = inspect.signature(Clevr3DGenerator).parameters
    sphere_defaults = inspect.signature(sample_sphere_cameras).parameters
    for key in ("azimuth", "elevation", "radius", "fovy"):
        want = plain(cl_defaults[key].default)
        assert clevr[key] == want and plain(sphere_defaults[key].default) == want, key

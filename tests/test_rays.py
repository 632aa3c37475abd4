"""The one ray function against the camera convention and against rendered datasets."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import blockrl  # noqa: F401
from blockrl.data.clevr_scene import CLEVR_HALF_EXTENT
from blockrl.data.generate import generate_dataset
from blockrl.data.rays import get_rays, image_rays, pixel_grid
from blockrl.data.storage import load_dataset
from blockrl.envs.attributes import SIZE_HALF_EXTENT, SIZES
from blockrl.envs.cameras import intrinsics, look_at, project


def _distance_to_ray(points, origins, dirs):
    v = points - origins
    return (v - (v * dirs).sum(-1, keepdim=True) * dirs).norm(dim=-1)


@pytest.fixture(scope="module", params=["clevr3d", "franka3d"])
def dataset(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(request.param)
    target = {"clevr3d": "blockrl.data.clevr3d.Clevr3DGenerator", "franka3d": "blockrl.data.franka3d.Franka3DGenerator"}
    generate_dataset(dict(_target_=target[request.param], num_train=5, num_test=1, height=32, width=32, num_views=4),
                     root, seed=2, progress=False)
    half = CLEVR_HALF_EXTENT if request.param == "clevr3d" else SIZE_HALF_EXTENT
    return load_dataset(root, "train"), torch.tensor([half[s] for s in SIZES])


def test_pixel_grid_order():
    g = pixel_grid(2, 3)
    assert g.shape == (6, 2)
    assert g[1].tolist() == [1.5, 0.5] and g[3].tolist() == [0.5, 1.5]  # row-major: index i*W + j


def test_rays_follow_the_opencv_convention():
    ext = torch.tensor(look_at([1.0, 0.5, 0.8], [0.0, 0.0, 0.1]), dtype=torch.float32)
    K = torch.tensor(intrinsics(45.0, 32, 48), dtype=torch.float32)
    o, d = get_rays(ext, K, torch.tensor([[24.0, 16.0], [0.0, 0.0]]))
    assert torch.allclose(o, ext[:3, 3].expand(2, 3))
    assert torch.allclose(d[0], ext[:3, 2], atol=1e-6)  # principal point -> optical axis (camera +z)
    assert torch.allclose(d.norm(dim=-1), torch.ones(2))
    # the top-left corner ray leans towards camera -x (left) and -y (up)
    cam = ext[:3, :3].T @ d[1]
    assert cam[0] < 0 and cam[1] < 0 and cam[2] > 0
    # rays and project() invert each other
    pts = o + 0.7 * d
    uv, depth = project(pts.numpy(), ext.numpy(), K.numpy())
    assert np.allclose(uv, [[24.0, 16.0], [0.0, 0.0]], atol=1e-3) and np.all(depth > 0)
    o2, d2 = image_rays(ext.expand(3, 4, 4), K.expand(3, 3, 3), 32, 48)
    assert d2.shape == (3, 32 * 48, 3) and torch.allclose(d2[1, 0], get_rays(ext, K, torch.tensor([[0.5, 0.5]]))[1][0])
    with pytest.raises(ValueError, match="get_rays expects"):
        get_rays(ext[:3], K, torch.zeros(1, 2))


def test_ray_through_projected_object_centre_passes_near_the_object(dataset):
    """The issue's test: the ray through each object's projected centre passes within its size of the centre."""
    td, half = dataset
    S, V = td["pixels"].shape[:2]
    centres = td["object_pos"]  # [S,K,3]
    size = half[td["object_factors"][..., 1]]  # [S,K]
    n_checked = 0
    for s in range(S):
        for v in range(V):
            ext, K = td["cam_extrinsics"][s, v], td["cam_intrinsics"][s, v]
            uv, depth = project(centres[s].numpy(), ext.numpy(), K.numpy())
            assert np.all(depth > 0)
            o, d = get_rays(ext, K, torch.tensor(uv, dtype=torch.float32))
            dist = _distance_to_ray(centres[s], o, d)
            assert (dist < size[s]).all(), (s, v, dist, size[s])
            n_checked += len(dist)
    assert n_checked == S * V * centres.shape[1]


def test_ray_through_rendered_object_pixels_hits_the_object(dataset):
    """Rendering and stored cameras agree: rays through an object's segmentation pixels pass near its centre.

    Each pixel's ray must pass within the object's bounding sphere (sqrt(3) x half extent) plus one pixel's
    footprint at the object's depth.
    """
    td, half = dataset
    S, V, H, W = td["segmentation"].shape
    uv_all = pixel_grid(H, W)
    hits = 0
    for s in range(S):
        for v in range(V):
            ext, K = td["cam_extrinsics"][s, v], td["cam_intrinsics"][s, v]
            o, d = get_rays(ext, K, uv_all)
            seg = td["segmentation"][s, v].reshape(-1)
            for k in range(td["object_pos"].shape[1]):
                mask = seg == 2 + k
                if not mask.any():
                    continue
                c = td["object_pos"][s, k]
                depth = (c - ext[:3, 3]).norm()
                tol = np.sqrt(3.0) * half[td["object_factors"][s, k, 1]] + 1.5 * depth / K[0, 0]
                dist = _distance_to_ray(c.expand(int(mask.sum()), 3), o[mask], d[mask])
                assert (dist < tol).all(), (s, v, k, float(dist.max()), float(tol))
                hits += 1
    assert hits > S * V  # objects are seen


def test_plane_octaves_encode_where_rays_meet_the_table():
    """ray_encoding.plane_octaves: the world x, y where a ray meets z = plane_height, the same from every camera."""
    from blockrl.encoders.ray_encoding import RayEncoder

    enc = RayEncoder(origin_octaves=2, dir_octaves=2, plane_octaves=3, plane_start=0, plane_far=2.0)
    assert enc.out_dim == 6 * 4 + 4 * 3
    point = torch.tensor([0.1, -0.2, 0.0])
    origins = torch.tensor([[0.0, 0.0, 1.0], [0.8, 0.3, 0.5], [-0.5, -0.9, 0.7]])
    dirs = torch.nn.functional.normalize(point - origins, dim=-1)
    hit = enc.plane_hit(origins, dirs)
    torch.testing.assert_close(hit, point[:2].expand(3, 2))
    code = enc(origins, dirs)[..., 24:]  # the plane block: equal for three cameras seeing one table point
    torch.testing.assert_close(code, code[:1].expand(3, -1))
    up = enc.plane_hit(torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([[0.6, 0.0, 0.8]]))  # never meets the table
    torch.testing.assert_close(up, torch.tensor([[1.2, 0.0]]))  # plane_far = 2 m along the ray
    default = RayEncoder(origin_octaves=2, dir_octaves=2)
    assert default.out_dim == 24 and default.plane is None

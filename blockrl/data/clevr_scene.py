"""A robot-less CLEVR-like scene for the ``clevr3d`` dataset (MJCF built with ``dm_control.mjcf``).

A grey floor, a plain grey sky, K objects (cube / cylinder / sphere, two sizes, nine training colors, matte or
glossy) and V cameras that :meth:`ClevrScene.render` places anywhere on the upper hemisphere.

The scene is built once; per scene only model fields change (geom type and size, material color and
specularity, mocap poses, camera poses), so one ``ClevrScene`` renders thousands of scenes without recompiling.

Segmentation follows the franka3d id scheme so every downstream module reads one scheme:
``0`` background (floor, sky), ``1`` agent (unused here: clevr3d has no robot), ``2 + i`` object ``i``.
Cameras follow :mod:`blockrl.envs.cameras` (OpenCV camera-to-world extrinsics, K from fovy).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from blockrl.envs.attributes import MATERIALS, OBJECT_ID_OFFSET, ObjectSpec
from blockrl.envs.cameras import CameraPose, intrinsics, look_at, spherical_eye

# Half-extents (metres) of the two clevr3d sizes. Bigger than the push task's blocks so that objects cover
# enough pixels at 64x64 under cameras about 1.3 m away.
CLEVR_HALF_EXTENT = {"small": 0.06, "large": 0.1}
# (specular, shininess) of the two materials: glossy objects show a highlight, matte ones none.
MATERIAL_SPECULAR = {"matte": (0.0, 0.0), "glossy": (0.9, 0.9)}


def opencv_to_mujoco_quat(extrinsics: np.ndarray) -> np.ndarray:
    """MuJoCo camera quaternion (w, x, y, z) for an OpenCV camera-to-world pose (MuJoCo looks down -z, y up)."""
    import mujoco

    rot = np.asarray(extrinsics, dtype=np.float64)[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1).copy())
    return quat


def sample_sphere_cameras(
    rng: np.random.Generator,
    n: int,
    target=(0.0, 0.0, 0.0),
    azimuth=(-180.0, 180.0),
    elevation=(30.0, 65.0),
    radius=(0.9, 1.1),
    fovy: float = 45.0,
    prefix: str = "random",
) -> list[CameraPose]:
    """``n`` cameras uniformly in azimuth/elevation/radius ranges, looking at ``target`` (full circle allowed)."""
    poses = []
    for i in range(n):
        az, el, r = rng.uniform(*azimuth), rng.uniform(*elevation), rng.uniform(*radius)
        eye = spherical_eye(target, az, el, r)
        poses.append(CameraPose(f"{prefix}{i}", look_at(eye, target), fovy))
    return poses


class ClevrScene:
    """K objects on a floor, rendered from V movable cameras. Render-only (no physics is stepped)."""

    def __init__(
        self,
        num_objects: int = 3,
        num_cameras: int = 6,
        height: int = 64,
        width: int = 64,
        half_extent: dict | None = None,
        floor_rgb: Sequence[float] = (0.6, 0.6, 0.6),
        sky_rgb: Sequence[float] = (0.6, 0.6, 0.6),
    ) -> None:
        from dm_control import mjcf
        import mujoco

        if num_objects < 1 or num_cameras < 1:
            raise ValueError(f"ClevrScene needs num_objects >= 1 and num_cameras >= 1, got {num_objects}, {num_cameras}")
        self.num_objects, self.num_cameras = num_objects, num_cameras
        self.height, self.width = height, width
        self.half_extent = dict(CLEVR_HALF_EXTENT if half_extent is None else half_extent)
        root = mjcf.RootElement(model="clevr3d")
        root.visual.quality.shadowsize = 0
        root.visual.__getattr__("global").offwidth = max(width, 64)
        root.visual.__getattr__("global").offheight = max(height, 64)
        root.visual.headlight.ambient = (0.35, 0.35, 0.35)
        root.visual.headlight.diffuse = (0.3, 0.3, 0.3)
        root.visual.headlight.specular = (0.1, 0.1, 0.1)
        root.visual.rgba.haze = (*sky_rgb, 1.0)
        root.asset.add("texture", name="sky", type="skybox", builtin="flat", rgb1=sky_rgb, rgb2=sky_rgb,
                       width=8, height=8)
        root.asset.add("material", name="floor", rgba=(*floor_rgb, 1.0), specular=0.0, shininess=0.0)
        root.worldbody.add("light", name="sun", directional=True, pos=(0.3, 0.2, 2.0), dir=(-0.3, -0.2, -1.0),
                           diffuse=(0.55, 0.55, 0.55), specular=(0.5, 0.5, 0.5), castshadow=False)
        root.worldbody.add("geom", name="floor", type="plane", size=(4, 4, 0.1), material="floor")
        for i in range(num_objects):
            root.asset.add("material", name=f"obj{i}", rgba=(1, 1, 1, 1))
            body = root.worldbody.add("body", name=f"obj{i}", mocap=True, pos=(0, 0, -1))
            body.add("geom", name=f"obj{i}", type="box", size=(0.05, 0.05, 0.05), material=f"obj{i}",
                     contype=0, conaffinity=0)
        for v in range(num_cameras):
            root.worldbody.add("camera", name=f"cam{v}", pos=(1, 0, 1), quat=(1, 0, 0, 0))
        self.physics = mjcf.Physics.from_mjcf_model(root)
        model = self.physics.model
        self._geom_ids = [model.name2id(f"obj{i}", "geom") for i in range(num_objects)]
        self._mat_ids = [model.name2id(f"obj{i}", "material") for i in range(num_objects)]
        self._cam_ids = [model.name2id(f"cam{v}", "camera") for v in range(num_cameras)]
        # geom id -> segmentation label (lookup table; index ngeom holds the "no geom" background label)
        self._seg_lut = np.zeros(model.ngeom + 1, dtype=np.uint8)
        for i, g in enumerate(self._geom_ids):
            self._seg_lut[g] = OBJECT_ID_OFFSET + i
        self._renderer = mujoco.Renderer(model.ptr, height=height, width=width)
        self._geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: comparing arrays with the enum is slow
        self._cameras: list[CameraPose] = []
        self.specs: list[ObjectSpec] = []

    # --- scene content ---------------------------------------------------------------------------------------
    def set_objects(self, specs: Sequence[ObjectSpec]) -> None:
        """Shape, size, color and material of each object (``len(specs) == num_objects``)."""
        import mujoco

        if len(specs) != self.num_objects:
            raise ValueError(f"ClevrScene has {self.num_objects} objects, got {len(specs)} specs")
        model = self.physics.model
        for spec, g, m in zip(specs, self._geom_ids, self._mat_ids):
            if spec.material not in MATERIALS:
                raise ValueError(f"unknown material {spec.material!r}; allowed values are {list(MATERIALS)}")
            h = self.half_extent[spec.size]
            if spec.shape == "cube":
                model.geom_type[g], model.geom_size[g] = mujoco.mjtGeom.mjGEOM_BOX, (h, h, h)
            elif spec.shape == "cylinder":
                model.geom_type[g], model.geom_size[g] = mujoco.mjtGeom.mjGEOM_CYLINDER, (h, h, 0.0)
            elif spec.shape == "sphere":
                model.geom_type[g], model.geom_size[g] = mujoco.mjtGeom.mjGEOM_SPHERE, (h, 0.0, 0.0)
            else:
                raise ValueError(f"clevr3d shape {spec.shape!r} unsupported; allowed values are ['cube', 'cylinder', 'sphere']")
            model.geom_rbound[g] = h * np.sqrt(3.0)
            model.mat_rgba[m] = (*spec.rgb, 1.0)
            model.mat_specular[m], model.mat_shininess[m] = MATERIAL_SPECULAR[spec.material]
        self.specs = list(specs)

    def set_object_poses(self, xy: np.ndarray, yaw: np.ndarray | None = None) -> np.ndarray:
        """Place objects resting on the floor at ``xy [K,2]`` with yaw (radians); returns centres ``[K,3]``."""
        if not self.specs:
            raise RuntimeError("call set_objects before set_object_poses")
        xy = np.asarray(xy, dtype=np.float64).reshape(self.num_objects, 2)
        yaw = np.zeros(self.num_objects) if yaw is None else np.asarray(yaw, dtype=np.float64)
        centres = np.zeros((self.num_objects, 3))
        for i, spec in enumerate(self.specs):
            centres[i] = (xy[i, 0], xy[i, 1], self.half_extent[spec.size])
            self.physics.data.mocap_pos[i] = centres[i]
            self.physics.data.mocap_quat[i] = (np.cos(yaw[i] / 2), 0.0, 0.0, np.sin(yaw[i] / 2))
        return centres

    def set_cameras(self, cameras: Sequence[CameraPose]) -> None:
        if len(cameras) != self.num_cameras:
            raise ValueError(f"ClevrScene has {self.num_cameras} cameras, got {len(cameras)} poses")
        model = self.physics.model
        for cam, c in zip(cameras, self._cam_ids):
            model.cam_pos[c] = cam.position
            model.cam_quat[c] = opencv_to_mujoco_quat(cam.extrinsics)
            model.cam_fovy[c] = cam.fovy
        self._cameras = list(cameras)

    def camera_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Extrinsics ``[V,4,4]`` and intrinsics ``[V,3,3]`` (float32) of the current cameras."""
        ext = np.stack([c.extrinsics for c in self._cameras]).astype(np.float32)
        K = np.stack([intrinsics(c.fovy, self.height, self.width) for c in self._cameras]).astype(np.float32)
        return ext, K

    # --- rendering ---------------------------------------------------------------------------------------------
    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB ``[V,H,W,3]`` uint8 and segmentation ``[V,H,W]`` uint8 (0 background, 2+i object i)."""
        import mujoco

        if not self._cameras:
            raise RuntimeError("call set_cameras before render")
        mujoco.mj_forward(self.physics.model.ptr, self.physics.data.ptr)
        r = self._renderer
        rgb = np.empty((self.num_cameras, self.height, self.width, 3), dtype=np.uint8)
        seg = np.empty((self.num_cameras, self.height, self.width), dtype=np.uint8)
        for v, c in enumerate(self._cam_ids):
            r.update_scene(self.physics.data.ptr, camera=c)
            r.disable_segmentation_rendering()
            rgb[v] = r.render()
            r.enable_segmentation_rendering()
            ids = r.render()
            geom = np.where((ids[..., 1] == self._geom_type) & (ids[..., 0] >= 0), ids[..., 0], -1)
            seg[v] = self._seg_lut[geom]  # -1 -> last entry = background
        r.disable_segmentation_rendering()
        return rgb, seg

    def close(self) -> None:
        self._renderer.close()

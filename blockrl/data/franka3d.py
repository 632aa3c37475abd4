"""The ``franka3d`` scene generator (the paper's IsaacGym3D, in MuJoCo): the push task's table, Panda and objects.

Per scene: K objects (default 3) with random shape (cube, cylinder, cone), size and training color (the split's
allowed (shape, color) pairs; ``split=train`` keeps the compositional-generalisation pairs held out), at
non-overlapping random xy on the table with random yaw; the arm in a random pose; V cameras on the front
hemisphere (azimuth -90..90 degrees) looking at the workspace; optionally the fixed RL views too.

Robot poses (``robot_pose``):
- ``actions`` (default, as the paper's "random actions"): the arm starts at rest with its pusher tip at a
  uniformly random point of the workspace box, then takes ``num_actions`` random end-effector actions (deltas in
  ``[-1,1]^3`` times ``action_scale`` metres, the push task's controller and physics), pushing any object in its way.
  ``object_pos`` is read after the actions; a scene whose object leaves the table is redrawn.
- ``ik``: the tip at a random workspace point by the env controller's IK from a perturbed home posture (static,
  objects untouched; poses whose tip would sit inside an object are redrawn).
- ``joints``: home posture plus uniform joint noise of ``joint_noise`` radians, within limits, tip above the table.

Stored keys (per scene): ``pixels [V,H,W,3]`` uint8, ``segmentation [V,H,W]``, ``cam_extrinsics [V,4,4]``,
``cam_intrinsics [V,3,3]``, ``object_factors [K,F]``, ``object_pos [K,3]`` and ``ee_pos [3]``; with
``fixed_views`` also ``fixed_pixels [Vf,H,W,3]``, ``fixed_segmentation``, ``fixed_cam_extrinsics``,
``fixed_cam_intrinsics`` (views in ``fixed_views`` order).
Segmentation: 0 background (table, floor, pedestal), 1 robot, 2+i object i.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from blockrl.data.sampling import sample_positions
from blockrl.envs import attributes as A
from blockrl.envs.cameras import CameraPose, HemisphereSampler

ROBOT_POSES = ("actions", "ik", "joints")


class Franka3DGenerator:
    """Builds one ``TabletopScene`` (robot + K object slots) and samples scenes from a per-scene generator."""

    name = "franka3d"
    factor_names = A.FACTOR_NAMES

    def __init__(
        self,
        name: str = "franka3d",
        num_train: int = 32,
        num_test: int = 8,
        height: int = 64,
        width: int = 64,
        num_views: int = 6,
        num_objects: int = 3,
        split: str = "train",
        shapes: Sequence[str] = A.ENV_SHAPES,
        heldout_pairs: Sequence[Sequence[str]] = A.DEFAULT_HELDOUT_PAIRS,
        area: Sequence[float] = (0.15, 0.2),
        robot_pose: str = "actions",
        num_actions: int = 4,
        action_scale: float = 0.125,
        workspace_low: Sequence[float] = (-0.24, -0.28, 0.02),
        workspace_high: Sequence[float] = (0.2, 0.28, 0.35),
        joint_noise: float = 0.6,
        camera_target: Sequence[float] = (-0.1, 0.0, 0.02),
        azimuth: Sequence[float] = (-90.0, 90.0),
        elevation: Sequence[float] = (35.0, 65.0),
        radius: Sequence[float] = (0.6, 0.8),
        fovy: float = 45.0,
        fixed_views: Sequence[str] = ("front", "left", "right"),
    ) -> None:
        if name != self.name:
            raise ValueError(f"Franka3DGenerator got name={name!r}; expected {self.name!r}")
        if robot_pose not in ROBOT_POSES:
            raise ValueError(f"robot_pose={robot_pose!r}; allowed values are {list(ROBOT_POSES)}")
        if height != width:
            raise ValueError(f"franka3d renders square images (the env's renderer); got height={height}, width={width}")
        self.num_train, self.num_test = int(num_train), int(num_test)
        self.height, self.width = int(height), int(width)
        self.num_views, self.num_objects = int(num_views), int(num_objects)
        self.sampler = A.AttributeSampler(split=split, shapes=shapes, heldout_pairs=heldout_pairs)
        self.shapes = tuple(shapes)
        self.area = tuple(float(a) for a in area)
        self.robot_pose = robot_pose
        self.workspace = (np.asarray(workspace_low, float), np.asarray(workspace_high, float))
        self.joint_noise = float(joint_noise)
        self.num_actions, self.action_scale = int(num_actions), float(action_scale)
        self._controller = None
        self.cameras = HemisphereSampler(tuple(camera_target), tuple(azimuth), tuple(elevation), tuple(radius), fovy)
        from blockrl.envs.cameras import fixed_camera

        self.fixed = [fixed_camera(n, fovy) for n in fixed_views]
        self.fixed_names = list(fixed_views)
        self._scene = None

    @property
    def scene(self):
        if self._scene is None:  # built lazily: the main process of a multi-worker run never renders
            from blockrl.envs.scene import TabletopScene

            self._scene = TabletopScene(
                num_objects=self.num_objects, with_robot=True, image_size=self.height, shapes=self.shapes,
                max_views=max(self.num_views, len(self.fixed), 1),
            )
        return self._scene

    def counts(self) -> dict[str, int]:
        return {"train": self.num_train, "test": self.num_test}

    def keys(self) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        V, H, W, K = self.num_views, self.height, self.width, self.num_objects
        keys = {
            "pixels": ((V, H, W, 3), torch.uint8),
            "segmentation": ((V, H, W), torch.uint8),
            "cam_extrinsics": ((V, 4, 4), torch.float32),
            "cam_intrinsics": ((V, 3, 3), torch.float32),
            "object_factors": ((K, len(self.factor_names)), torch.int64),
            "object_pos": ((K, 3), torch.float32),
            "ee_pos": ((3,), torch.float32),
        }
        if self.fixed:
            Vf = len(self.fixed)
            keys.update({
                "fixed_pixels": ((Vf, H, W, 3), torch.uint8),
                "fixed_segmentation": ((Vf, H, W), torch.uint8),
                "fixed_cam_extrinsics": ((Vf, 4, 4), torch.float32),
                "fixed_cam_intrinsics": ((Vf, 3, 3), torch.float32),
            })
        return keys

    def vocabulary(self) -> dict:
        return {
            "factor_names": list(self.factor_names),
            "shapes": list(A.SHAPES), "sizes": list(A.SIZES), "colors": list(A.COLOR_NAMES),
            "used": {"shapes": list(self.shapes), "split": self.sampler.split,
                     "pairs": [list(p) for p in self.sampler.pairs]},
            "segmentation": {"0": "background", "1": "agent (robot)", "2+i": "object i"},
            "half_extent": dict(A.SIZE_HALF_EXTENT),
            "fixed_views": self.fixed_names,
        }

    # --- robot poses --------------------------------------------------------------------------------------------
    @property
    def controller(self):
        if self._controller is None:
            from blockrl.envs.controller import EEController

            lo, hi = self.workspace
            self._controller = EEController(self.scene, x_range=(lo[0], hi[0]), y_range=(lo[1], hi[1]),
                                            z_range=(lo[2], hi[2]))
        return self._controller

    def _tip_clear(self, obj_xy: np.ndarray, obj_h: np.ndarray) -> bool:
        tip = self.scene.ee_pos()
        near = np.linalg.norm(obj_xy - tip[:2], axis=1) < obj_h * np.sqrt(2) + 0.03
        return tip[2] >= 0.01 and not np.any(near & (tip[2] < 2 * obj_h + 0.02))

    def _pose_robot(self, rng: np.random.Generator, obj_xy: np.ndarray, obj_h: np.ndarray) -> None:
        """Put the arm in a random pose (``robot_pose``); ``actions`` also moves objects it pushes."""
        from blockrl.envs.panda import HOME_QPOS, JOINT_LIMITS

        lo, hi = JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1]
        scene = self.scene
        if self.robot_pose == "actions":
            ctrl = self.controller
            ctrl.reset_to(rng.uniform(*self.workspace))
            for _ in range(self.num_actions):
                ctrl.move(scene.ee_pos() + self.action_scale * rng.uniform(-1.0, 1.0, size=3))
            return
        for _ in range(50):
            if self.robot_pose == "ik":
                q0 = np.clip(HOME_QPOS + rng.uniform(-0.3, 0.3, size=7), lo, hi)
                q = self.controller.ik(rng.uniform(*self.workspace), q0)
            else:
                q = np.clip(HOME_QPOS + rng.uniform(-self.joint_noise, self.joint_noise, size=7), lo, hi)
            scene.set_robot_qpos(q)
            if self._tip_clear(obj_xy, obj_h):
                return  # otherwise redraw: the tip would be inside an object or the table

    # --- sampling -------------------------------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One scene as a dict of numpy arrays with the shapes of :meth:`keys`."""
        from blockrl.envs.scene import TABLE_HALF

        import mujoco

        scene = self.scene
        # fresh simulation state (warm-starts, actuator filters, time): a scene must not depend on the previous one
        mujoco.mj_resetData(scene.physics.model.ptr, scene.physics.data.ptr)
        for _ in range(20):  # redraw (from the same stream) in the rare case an object is pushed off the table
            specs = self.sampler.sample(rng, self.num_objects)
            half = np.array([s.half_extent for s in specs])
            ax, ay = self.area
            xy = sample_positions(rng, list(half * np.sqrt(2.0)), (-ax, -ay), (ax, ay))
            yaw = rng.uniform(0.0, np.pi / 2, size=self.num_objects)
            scene.set_objects(specs)
            scene.set_object_poses(xy, yaw)
            self._pose_robot(rng, xy, half)
            pos = scene.object_positions()[: self.num_objects]
            if np.all(np.abs(pos[:, :2]) < np.asarray(TABLE_HALF) - 0.01) and np.all(pos[:, 2] > 0.5 * half):
                break
        cams: list[CameraPose] = self.cameras.sample(rng, self.num_views)
        rgb, seg = scene.render(cams, height=self.height, width=self.width)
        ext, K = scene.camera_matrices(cams, self.height, self.width)
        out = {
            "pixels": rgb,
            "segmentation": seg,
            "cam_extrinsics": ext,
            "cam_intrinsics": K,
            "object_factors": np.array([s.factors() for s in specs], dtype=np.int64),
            "object_pos": pos.astype(np.float32),
            "ee_pos": scene.ee_pos().astype(np.float32),
        }
        if self.fixed:
            frgb, fseg = scene.render(self.fixed, height=self.height, width=self.width)
            fext, fK = scene.camera_matrices(self.fixed, self.height, self.width)
            out.update(fixed_pixels=frgb, fixed_segmentation=fseg, fixed_cam_extrinsics=fext, fixed_cam_intrinsics=fK)
        return out

    def close(self) -> None:
        self._controller = None
        if self._scene is not None:
            self._scene.close()
            self._scene = None

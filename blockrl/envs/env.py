"""``FrankaPushEnv``: the goal-conditioned multi-object push task as a TorchRL ``EnvBase``.

Episode (ECRL's set-up: spawn x in +-0.15 m, y in +-0.2 m, 0.0495 m spacing, 0.125 m per unit action, 3 Hz): K
objects are drawn from the attribute split and placed upright in the spawn region with a minimum spacing; goal
positions are drawn the same way; ``goal_pixels`` are rendered with the objects at the goal and the robot parked out
of the way; then the start state is set. Each step moves the pusher tip by ``action * action_scale`` metres (z
clamped 2-3.5 cm above the table) through the IK + joint-servo controller over one 1/3 s control period.

Reward, success and episode length are :mod:`blockrl.envs.task`'s (paper Eq. 11/12, ECRL's horizons): reward
``-mean_i ||g_i^d - g_i^a||_2`` over object xy positions, ``is_success`` every object within ``success_radius``
(xy). The env owns both settings: ``env.success_radius`` and ``env.horizon`` (``horizon_for(num_objects)`` unless
given: 30/50/100 steps for 1/2/3 objects, 150 for 4) are what training and evaluation read. An object leaving
the table ends the episode as ``truncated`` with ``off_table`` set. The time limit itself is the
``StepCounter`` that :mod:`blockrl.rl.envs` wraps every env in (``env.horizon`` steps in training).

``render=False`` gives the same state keys without ``pixels``, ``goal_pixels``, ``segmentation`` and the camera
matrices, and never creates a GL context (for state-based RL).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from blockrl.envs.attributes import (
    COLOR_NAMES, DEFAULT_HELDOUT_PAIRS, ENV_SHAPES, SHAPES, SIZES, AttributeSampler, ObjectSpec,
)
from blockrl.envs.cameras import FIXED_CAMERA_SPECS, CameraPose, HemisphereSampler, fixed_camera
from blockrl.envs.controller import EEController
from blockrl.envs.scene import TABLE_HALF, TabletopScene
from blockrl.envs.task import SUCCESS_RADIUS, horizon_for, is_success, push_reward

CAMERA_CHOICES = tuple(FIXED_CAMERA_SPECS) + ("random:N",)
MOVING_ORDERS = ("random", "first")
MAX_OBJECTS = 4


def parse_cameras(cameras) -> tuple[tuple[str, ...], int]:
    """``("front", ...)`` -> (names, 0); ``"random:N"`` -> ((), N). Raises on unknown names."""
    if not isinstance(cameras, str) and len(cameras) == 1 and str(cameras[0]).startswith("random:"):
        cameras = str(cameras[0])  # [random:N] from a config list
    if isinstance(cameras, str):
        if cameras.startswith("random:"):
            try:
                n = int(cameras.split(":", 1)[1])
            except ValueError:
                n = 0
            if n < 1:
                raise ValueError(f"cameras={cameras!r}: 'random:N' needs an integer N >= 1")
            return (), n
        cameras = [c.strip() for c in cameras.split(",") if c.strip()]
    names = tuple(str(c) for c in cameras)
    if not names:
        raise ValueError(f"cameras must name at least one camera; allowed values are {list(CAMERA_CHOICES)}")
    bad = [c for c in names if c not in FIXED_CAMERA_SPECS]
    if bad:
        raise ValueError(f"unknown camera {bad}; allowed values are {list(FIXED_CAMERA_SPECS)} or 'random:N'")
    return names, 0


class FrankaPushEnv(EnvBase):
    """Goal-conditioned Franka Panda push with K objects and V camera views (unbatched; batch with Serial/ParallelEnv).

    Args:
        num_objects: K objects per episode (1..4).
        cameras: fixed camera names (``front``, ``left``, ``right``) or ``"random:N"`` (N hemisphere cameras per
            episode; ``camera_sampler`` holds HemisphereSampler keyword arguments).
        image_size: H = W of every view.
        split: attribute split (``train|id|cg|cg_same_color|ood``); ``heldout_pairs`` and ``shapes`` configure it.
        seed: seeds the episode sampler (``set_seed`` re-seeds).
        render: False for the state-only env (no GL).
        segmentation: include ``segmentation`` (one extra render pass per step).
        action_scale: metres per unit action (ECRL: 0.125).
        control_hz, physics_timestep: control period and physics step (sub-steps = period / timestep).
        z_range, x_range, y_range: the pusher tip's workspace.
        spawn_x, spawn_y, min_spacing: object and goal spawn region and minimum centre spacing (ECRL's values);
            the spacing grows to keep bounding circles apart for large objects.
        success_radius: R (metres, xy) of ``is_success`` (ECRL: 0.04); ``env.success_radius``.
        horizon: episode length training and evaluation use, ``env.horizon`` (None:
            :func:`~blockrl.envs.task.horizon_for` ``(num_objects)``, ECRL's 30/50/100 for 1/2/3 objects, 150 for
            4); the env itself does not end episodes there.
        terminate_on_success: end the episode (``terminated``) once successful.
        ee_start: pusher tip position at the start of every episode; at the bottom of ``z_range`` (2 cm) by
            default, below a small object's top, so that the first sideways moves already touch objects.
        random_yaw: spawn objects with a random rotation about z.
        moving_objects: how many objects get a goal away from where they start (None: all of them). The others'
            goal is their start, so they are distractors to leave in place: ``num_objects=2 moving_objects=1`` is
            1-object push beside a second object (which one moves is drawn per episode). Not in the paper; a probe
            of what makes the K-object task hard, and a curriculum step towards it.
        moving_order: ``"random"`` draws which objects move per episode; ``"first"`` always moves the first
            ``moving_objects`` (object slot order), a probe that takes "which object is to be pushed" out of the task.
    """

    batch_locked = True

    def __init__(
        self,
        num_objects: int = 2,
        cameras: Sequence[str] | str = ("front", "left", "right"),
        image_size: int = 64,
        split: str = "train",
        seed: int = 0,
        render: bool = True,
        segmentation: bool = True,
        heldout_pairs: Sequence[Sequence[str]] = DEFAULT_HELDOUT_PAIRS,
        shapes: Sequence[str] = ENV_SHAPES,
        action_scale: float = 0.125,
        control_hz: float = 3.0,
        physics_timestep: float = 0.005,
        z_range: Sequence[float] = (0.02, 0.035),
        x_range: Sequence[float] = (-0.24, 0.20),
        y_range: Sequence[float] = (-0.28, 0.28),
        spawn_x: Sequence[float] = (-0.15, 0.15),
        spawn_y: Sequence[float] = (-0.2, 0.2),
        min_spacing: float = 0.0495,
        success_radius: float = SUCCESS_RADIUS,
        horizon: int | None = None,
        terminate_on_success: bool = False,
        ee_start: Sequence[float] = (-0.21, 0.0, 0.02),
        random_yaw: bool = False,
        moving_objects: int | None = None,
        moving_order: str = "random",
        camera_sampler: dict | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        if not 1 <= int(num_objects) <= MAX_OBJECTS:
            raise ValueError(f"num_objects must be in 1..{MAX_OBJECTS}, got {num_objects}")
        if int(image_size) < 8:
            raise ValueError(f"image_size must be >= 8, got {image_size}")
        if action_scale <= 0 or control_hz <= 0 or success_radius <= 0:
            raise ValueError("action_scale, control_hz and success_radius must be positive")
        self.num_objects = int(num_objects)
        self.set_moving_objects(moving_objects)
        if moving_order not in MOVING_ORDERS:
            raise ValueError(f"moving_order={moving_order!r}; allowed values are {list(MOVING_ORDERS)}")
        self.moving_order = moving_order
        self.image_size = int(image_size)
        self.render_pixels = bool(render)
        self.with_segmentation = bool(segmentation) and self.render_pixels
        self.camera_names, self.num_random_cameras = parse_cameras(cameras)
        self.num_views = len(self.camera_names) or self.num_random_cameras
        self.sampler = AttributeSampler(split, shapes=shapes, heldout_pairs=heldout_pairs)
        self.split = split
        self.camera_sampler = HemisphereSampler.from_config(camera_sampler)
        self.action_scale = float(action_scale)
        self.success_radius = float(success_radius)
        self.terminate_on_success = bool(terminate_on_success)
        self.horizon = horizon_for(self.num_objects, horizon)
        self.spawn_low = np.array([spawn_x[0], spawn_y[0]], dtype=np.float64)
        self.spawn_high = np.array([spawn_x[1], spawn_y[1]], dtype=np.float64)
        self.min_spacing = float(min_spacing)
        self.ee_start = np.asarray(ee_start, dtype=np.float64)
        self.random_yaw = bool(random_yaw)

        self.scene = TabletopScene(self.num_objects, with_robot=True, image_size=self.image_size,
                                   shapes=self.sampler.shapes, max_views=max(1, self.num_views),
                                   timestep=physics_timestep)
        self.controller = EEController(self.scene, control_dt=1.0 / control_hz, z_range=tuple(z_range),
                                       x_range=tuple(x_range), y_range=tuple(y_range))
        self.cameras: list[CameraPose] = [fixed_camera(n) for n in self.camera_names]
        self._goal_xy = np.zeros((self.num_objects, 2))
        self._factors = torch.zeros(self.num_objects, 3, dtype=torch.int64)
        self._goal_pixels: torch.Tensor | None = None
        self._cam_ext: torch.Tensor | None = None
        self._cam_int: torch.Tensor | None = None
        self._make_specs()
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        K, V, S = self.num_objects, self.num_views, self.image_size
        obs = dict(
            achieved_goal=Unbounded(shape=(K, 2), dtype=torch.float32),
            desired_goal=Unbounded(shape=(K, 2), dtype=torch.float32),
            object_pos=Unbounded(shape=(K, 3), dtype=torch.float32),
            object_factors=Bounded(
                low=torch.zeros(K, 3, dtype=torch.int64),
                high=torch.tensor([[len(SHAPES) - 1, len(SIZES) - 1, len(COLOR_NAMES) - 1]] * K, dtype=torch.int64),
                shape=(K, 3), dtype=torch.int64),
            ee_pos=Unbounded(shape=(3,), dtype=torch.float32),
            is_success=Binary(n=1, shape=(1,), dtype=torch.bool),
            off_table=Binary(n=1, shape=(1,), dtype=torch.bool),
        )
        if self.render_pixels:
            obs["pixels"] = Bounded(low=0, high=255, shape=(V, S, S, 3), dtype=torch.uint8)
            obs["goal_pixels"] = Bounded(low=0, high=255, shape=(V, S, S, 3), dtype=torch.uint8)
            obs["cam_extrinsics"] = Unbounded(shape=(V, 4, 4), dtype=torch.float32)
            obs["cam_intrinsics"] = Unbounded(shape=(V, 3, 3), dtype=torch.float32)
            if self.with_segmentation:
                obs["segmentation"] = Bounded(low=0, high=K + 1, shape=(V, S, S), dtype=torch.uint8)
        self.observation_spec = Composite(**obs, shape=())
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(3,), dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
            shape=(),
        )

    # ------------------------------------------------------------------ seeding and sampling
    def _set_seed(self, seed: int | None) -> int | None:
        self.rng = np.random.default_rng(seed)
        return seed

    def _spread(self, half: np.ndarray, fixed: np.ndarray | None = None, fixed_xy: np.ndarray | None = None
                ) -> np.ndarray:
        """xy positions [k,2] in the spawn region whose bounding circles keep the minimum spacing; rows where the
        bool mask ``fixed`` is set stay at ``fixed_xy``."""
        k = len(half)
        need = np.maximum(self.min_spacing, math.sqrt(2.0) * (half[:, None] + half[None, :]) + 0.005)
        for _ in range(1000):
            xy = self.rng.uniform(self.spawn_low, self.spawn_high, size=(k, 2))
            if fixed is not None:
                xy[fixed] = fixed_xy[fixed]
            dist = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1) + np.eye(k) * 1e9
            if (dist >= need).all():
                return xy
        raise RuntimeError(f"could not place {k} objects with spacing {self.min_spacing} in the spawn region")

    def _yaw(self) -> np.ndarray | None:
        return self.rng.uniform(-np.pi, np.pi, self.num_objects) if self.random_yaw else None

    # ------------------------------------------------------------------ observations
    def _observe(self) -> dict:
        pos = self.scene.object_positions()
        ag = pos[:, :2]
        off = bool(((np.abs(pos[:, 0]) > TABLE_HALF[0]) | (np.abs(pos[:, 1]) > TABLE_HALF[1])
                    | (pos[:, 2] < -0.02)).any()) or not np.isfinite(pos).all()
        out = dict(
            achieved_goal=torch.as_tensor(ag, dtype=torch.float32),
            desired_goal=torch.as_tensor(self._goal_xy, dtype=torch.float32),
            object_pos=torch.as_tensor(pos, dtype=torch.float32),
            object_factors=self._factors.clone(),
            ee_pos=torch.as_tensor(self.scene.ee_pos(), dtype=torch.float32),
            is_success=torch.tensor([bool(is_success(ag, self._goal_xy, self.success_radius))]),
            off_table=torch.tensor([off]),
            reward=torch.tensor([float(push_reward(ag, self._goal_xy))], dtype=torch.float32),
        )
        if self.render_pixels:
            rgb, seg = self.scene.render(self.cameras, segmentation=self.with_segmentation)
            out["pixels"] = torch.from_numpy(rgb)
            out["goal_pixels"] = self._goal_pixels
            out["cam_extrinsics"] = self._cam_ext
            out["cam_intrinsics"] = self._cam_int
            if self.with_segmentation:
                out["segmentation"] = torch.from_numpy(seg)
        return out

    def set_moving_objects(self, moving_objects: int | None) -> None:
        """How many objects get a goal away from their start from the next reset on (None: all of them); what
        ``rl.curriculum`` changes between stages."""
        if moving_objects is not None and not 1 <= int(moving_objects) <= self.num_objects:
            raise ValueError(f"moving_objects must be in 1..num_objects={self.num_objects} (or null), "
                             f"got {moving_objects}")
        self.moving_objects = self.num_objects if moving_objects is None else int(moving_objects)

    # ------------------------------------------------------------------ EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        specs: list[ObjectSpec] = self.sampler.sample(self.rng, self.num_objects)
        self.object_specs = specs
        self.scene.set_objects(specs)
        self.scene.reset_state()
        self._factors = torch.tensor([s.factors() for s in specs], dtype=torch.int64)
        half = self.scene.object_half_extents()
        start_xy = self._spread(half)
        if self.moving_objects == self.num_objects:
            goal_xy = self._spread(half)
        else:  # the goal of the objects that stay is their start; the others' goals keep clear of them
            k = self.num_objects
            stay = np.ones(k, dtype=bool)
            order = self.rng.permutation(k) if self.moving_order == "random" else np.arange(k)
            stay[order[: self.moving_objects]] = False
            goal_xy = self._spread(half, fixed=stay, fixed_xy=start_xy)
        start_yaw, goal_yaw = self._yaw(), self._yaw()
        if self.num_random_cameras:
            self.cameras = self.camera_sampler.sample(self.rng, self.num_random_cameras)
        self._goal_xy = goal_xy
        if self.render_pixels:
            ext, K = self.scene.camera_matrices(self.cameras)
            self._cam_ext, self._cam_int = torch.from_numpy(ext), torch.from_numpy(K)
            self.scene.park_robot()
            self.scene.set_object_poses(goal_xy, goal_yaw)
            self._goal_pixels = torch.from_numpy(self.scene.render(self.cameras, segmentation=False)[0])
        self.scene.set_object_poses(start_xy, start_yaw)
        self.controller.reset_to(self.ee_start)
        obs = self._observe()
        obs.pop("reward")
        false = torch.zeros(1, dtype=torch.bool)
        obs.update(done=false.clone(), terminated=false.clone(), truncated=false.clone())
        return TensorDict(obs, batch_size=(), device=self.device)

    def render_goal(self, segmentation: bool = True):
        """The current episode's goal scene as ``(rgb [V,H,W,3], seg [V,H,W] | None)``; the state is restored."""
        if not self.render_pixels:
            raise RuntimeError("render_goal needs render=True")
        phys = self.scene.physics
        state = phys.get_state().copy()
        ctrl = phys.data.ctrl.copy()
        self.scene.park_robot()
        quats = self.scene.object_quats()
        yaw = 2.0 * np.arctan2(quats[:, 3], quats[:, 0]) if self.random_yaw else None
        self.scene.set_object_poses(self._goal_xy, yaw)
        out = self.scene.render(self.cameras, segmentation=segmentation)
        phys.set_state(state)
        phys.data.ctrl[:] = ctrl
        phys.forward()
        return out

    def _check_action(self, action: torch.Tensor) -> np.ndarray:
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"action must be a torch.Tensor, got {type(action).__name__}")
        if action.shape != (3,):
            raise ValueError(f"action must have shape (3,) (end-effector dx, dy, dz in [-1, 1]), "
                             f"got {tuple(action.shape)}")
        a = action.detach().to("cpu", torch.float64).numpy()
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite (no NaN or inf), got {a.tolist()}")
        return np.clip(a, -1.0, 1.0)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = self._check_action(tensordict.get("action"))
        self.controller.move(self.scene.ee_pos() + self.action_scale * a)
        obs = self._observe()
        truncated = obs["off_table"].clone()
        terminated = obs["is_success"].clone() if self.terminate_on_success else torch.zeros(1, dtype=torch.bool)
        obs.update(done=terminated | truncated, terminated=terminated, truncated=truncated)
        return TensorDict(obs, batch_size=(), device=self.device)

    def close(self, *, raise_if_closed: bool = True):
        scene = getattr(self, "scene", None)
        if scene is not None:
            scene.close()
            self.scene = None
        return super().close(raise_if_closed=raise_if_closed)

"""blockrl.envs: the goal-conditioned Franka Panda tabletop push task (MuJoCo via dm_control).

API (world frame z up, metres; table top z = 0, centre at the origin; robot base at ``scene.ROBOT_BASE``, -x):

- ``attributes``: ``ObjectSpec(shape, size, color)``, ``AttributeSampler(split).sample(rng, k)``, vocabularies.
- ``cameras``: ``CameraPose(name, extrinsics, fovy)`` (OpenCV camera-to-world), ``fixed_camera("front"|"left"|
  "right")``, ``HemisphereSampler(...).sample(rng, n)``, ``look_at``, ``intrinsics``, ``project``.
- ``scene.TabletopScene(num_objects, with_robot=True, image_size=64, shapes=ENV_SHAPES, max_views=8)``:
  ``set_objects(specs)`` (fewer specs park the remaining slots), ``set_object_poses(xy [k,2] | xyz [k,3], yaw=None)``,
  ``object_positions() -> [K,3]``, ``set_robot_qpos(q[7])``, ``park_robot()`` (arm folded up, off the table),
  ``robot_qpos()``, ``ee_pos()``, ``step(nstep)``,
  ``render(cameras, segmentation=True, height=None, width=None) -> (rgb [V,H,W,3] uint8, seg [V,H,W] uint8)``
  (seg: 0 background = table/floor/pedestal, 1 robot, 2+i object slot i), and
  ``camera_matrices(cameras, height=None, width=None) -> (extrinsics [V,4,4], intrinsics [V,3,3])`` float32.
  The physics is ``scene.physics`` (a ``dm_control.mjcf.Physics``); a GL context is created on first render only.
- ``controller.EEController(scene, control_dt=1/3, z_range=(0.02, 0.035), x_range, y_range)``: ``move(target)``
  runs one control period (differential IK -> joint position servos), ``reset_to(target)`` places the arm at rest,
  ``ik(target)``, ``clamp(target)``.
- ``FrankaPushEnv(num_objects=2, cameras=("front","left","right") | "random:N", image_size=64, split="train",
  seed=0, render=True, segmentation=True, action_scale=0.125, control_hz=3, success_radius=0.04, horizon=None, ...)``:
  unbatched TorchRL ``EnvBase``. Keys: ``pixels``/``goal_pixels [V,H,W,3] uint8``,
  ``cam_extrinsics [V,4,4]``, ``cam_intrinsics [V,3,3]``, ``segmentation [V,H,W] uint8``, ``achieved_goal``/
  ``desired_goal [K,2]``, ``object_pos [K,3]``, ``object_factors [K,3] int64``, ``ee_pos [3]``, ``is_success [1]``,
  ``off_table [1]``, ``reward [1]``, ``done``/``terminated``/``truncated [1]``; ``action [3]`` in [-1, 1].
  ``render=False`` drops the four image/camera keys and never creates a GL context. ``env.horizon`` is the episode
  length for ``StepCounter`` (30/50/100/150 for 1-4 objects) and ``env.success_radius`` the R of ``is_success``:
  the one source of both settings for training and evaluation; ``env.render_goal()`` renders the goal scene with its
  segmentation; ``env.scene`` / ``env.controller`` are the objects above.
- ``task``: the task's one definition, for the env, HER, the diagnostics and the metrics (torch or numpy):
  ``goal_distance(achieved [...,K,2], desired [...,K,2]) -> [...,K]``, ``push_reward -> [...]`` (Eq. 11),
  ``is_success(..., radius) -> [...]`` (Eq. 12), ``moved_objects``, ``horizon_for(num_objects, horizon=None)``
  (ECRL's 30/50/100 for 1/2/3 objects, 50 more per object beyond), ``SUCCESS_RADIUS`` (0.04 m).
"""
from blockrl.envs.attributes import AttributeSampler, ObjectSpec
from blockrl.envs.cameras import CameraPose, HemisphereSampler, fixed_camera

__all__ = ["AttributeSampler", "ObjectSpec", "CameraPose", "HemisphereSampler", "fixed_camera",
           "TabletopScene", "EEController", "FrankaPushEnv"]


def __getattr__(name):  # lazy: importing blockrl.envs must not pull in mujoco until needed
    if name == "TabletopScene":
        from blockrl.envs.scene import TabletopScene
        return TabletopScene
    if name == "EEController":
        from blockrl.envs.controller import EEController
        return EEController
    if name == "FrankaPushEnv":
        from blockrl.envs.env import FrankaPushEnv
        return FrankaPushEnv
    raise AttributeError(f"module 'blockrl.envs' has no attribute {name!r}")

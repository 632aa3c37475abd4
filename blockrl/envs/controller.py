"""End-effector position control for the Panda: differential IK once per control period + joint position servos.

Why this design: the action is an end-effector delta, but the hand must be moved by the arm's joints (no
teleporting). Solving damped-least-squares IK on a scratch ``MjData`` (kinematics only, a few iterations) once per
control period and letting the low-passed position actuators track the joint target for all sub-steps keeps the
per-step Python work constant: the sub-steps run inside one ``mj_step(nstep=...)`` call.

The orientation is held at the "ready" posture's hand orientation (pusher pointing straight down); the IK
null space pulls the arm towards that posture, which keeps the elbow up and the wrist away from the objects.
"""
from __future__ import annotations

import mujoco
import numpy as np

from blockrl.envs import panda as panda_lib
from blockrl.envs.scene import TabletopScene


class EEController:
    """Moves the pusher tip of ``scene``'s Panda towards Cartesian targets.

    Args:
        scene: a :class:`TabletopScene` built with the robot.
        control_dt: seconds per control period (ECRL: 3 Hz).
        z_range: allowed tip height above the table (m); ECRL clamps 2-3.5 cm.
        x_range, y_range: the tip's workspace over the table (the arm reaches 0.30-0.75 m from its base).
        ik_iters, ik_tol, ik_damping: damped least squares settings.
    """

    def __init__(
        self,
        scene: TabletopScene,
        control_dt: float = 1.0 / 3.0,
        z_range: tuple[float, float] = (0.02, 0.035),
        x_range: tuple[float, float] = (-0.24, 0.20),
        y_range: tuple[float, float] = (-0.28, 0.28),
        ik_iters: int = 30,
        ik_tol: float = 2e-4,
        ik_damping: float = 0.02,
        rot_weight: float = 0.5,
    ) -> None:
        if not scene.with_robot:
            raise ValueError("EEController needs a scene built with with_robot=True")
        for name, (lo, hi) in (("z_range", z_range), ("x_range", x_range), ("y_range", y_range)):
            if lo > hi:
                raise ValueError(f"{name} {(lo, hi)}: low > high")
        self.scene = scene
        self.model = scene.physics.model.ptr
        self.timestep = float(self.model.opt.timestep)
        self.n_substeps = max(1, int(round(control_dt / self.timestep)))
        self.control_dt = self.n_substeps * self.timestep
        self.low = np.array([x_range[0], y_range[0], z_range[0]], dtype=np.float64)
        self.high = np.array([x_range[1], y_range[1], z_range[1]], dtype=np.float64)
        self.ik_iters, self.ik_tol, self.ik_damping, self.rot_weight = ik_iters, ik_tol, ik_damping, rot_weight
        self._scratch = mujoco.MjData(self.model)
        self._qadr, self._vadr, self._site = scene._arm_qadr, scene._arm_vadr, scene._ee_site
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))
        self._limits = panda_lib.JOINT_LIMITS
        # target orientation: the hand at the "ready" posture
        self._scratch.qpos[self._qadr] = panda_lib.HOME_QPOS
        mujoco.mj_kinematics(self.model, self._scratch)
        self.target_rot = self._scratch.site_xmat[self._site].reshape(3, 3).copy()

    def clamp(self, target) -> np.ndarray:
        return np.clip(np.asarray(target, dtype=np.float64), self.low, self.high)

    def ik(self, target, q_init=None) -> np.ndarray:
        """Joint angles [7] that put the tip at ``target`` with the pusher pointing down (damped least squares)."""
        d = self._scratch
        q = np.array(self.scene.robot_qpos() if q_init is None else q_init, dtype=np.float64)
        target = np.asarray(target, dtype=np.float64)
        lam2 = self.ik_damping**2
        for _ in range(self.ik_iters):
            d.qpos[self._qadr] = q
            mujoco.mj_kinematics(self.model, d)
            pos = d.site_xpos[self._site]
            rot = d.site_xmat[self._site].reshape(3, 3)
            err_p = target - pos
            err_r = 0.5 * np.cross(rot.T, self.target_rot.T).sum(axis=0)
            if np.linalg.norm(err_p) < self.ik_tol and np.linalg.norm(err_r) < 10 * self.ik_tol:
                break
            mujoco.mj_comPos(self.model, d)
            mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self._site)
            J = np.concatenate([self._jacp[:, self._vadr], self.rot_weight * self._jacr[:, self._vadr]])
            err = np.concatenate([err_p, self.rot_weight * err_r])
            JJt = J @ J.T + lam2 * np.eye(6)
            dq = J.T @ np.linalg.solve(JJt, err)
            # null space: drift towards the ready posture
            Jpinv = J.T @ np.linalg.inv(JJt)
            dq += (np.eye(7) - Jpinv @ J) @ (0.1 * (panda_lib.HOME_QPOS - q))
            q = np.clip(q + dq, self._limits[:, 0], self._limits[:, 1])
        return q

    def command(self, target) -> np.ndarray:
        """Set the joint servos towards the (clamped) tip ``target``; returns the clamped target."""
        target = self.clamp(target)
        q = self.ik(target)
        self.scene.physics.data.ctrl[self.scene._arm_act] = q
        return target

    def move(self, target) -> np.ndarray:
        """One control period: command ``target`` and run the physics sub-steps."""
        target = self.command(target)
        self.scene.step(self.n_substeps)
        return target

    def reset_to(self, target) -> np.ndarray:
        """Place the arm at rest with its tip at ``target`` (joint angles from IK; used at episode reset)."""
        target = self.clamp(target)
        q = self.ik(target, panda_lib.HOME_QPOS)
        self.scene.set_robot_qpos(q)
        return q

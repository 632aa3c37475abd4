"""End-effector position control for the Panda: differential IK once per control period + joint position servos.

Why this design: the action is an end-effector delta, but the hand must be moved by the arm's joints (no
teleporting). Solving damped-least-squares IK on a scratch ``MjData`` (kinematics only, a few iterations) once per
control period and letting the low-passed position actuators track the joint target for all sub-steps keeps the
per-step Python work constant: the sub-steps run in a few ``mj_step(nstep=...)`` calls (the servo targets are
ramped over the period, see :meth:`EEController.move`).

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
        ramp_fraction, ramp_chunks: the servo targets move to the new joint angles linearly over this fraction
            of the control period, in this many pieces (see :meth:`move`).
    """

    def __init__(
        self,
        scene: TabletopScene,
        control_dt: float = 1.0 / 3.0,
        z_range: tuple[float, float] = (0.02, 0.035),
        x_range: tuple[float, float] = (-0.24, 0.20),
        y_range: tuple[float, float] = (-0.28, 0.28),
        ik_iters: int = 12,
        ik_tol: float = 5e-4,
        ik_damping: float = 0.02,
        rot_weight: float = 0.5,
        ramp_fraction: float = 0.6,
        ramp_chunks: int = 8,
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
        if not 0.0 < ramp_fraction <= 1.0 or ramp_chunks < 1:
            raise ValueError(f"ramp_fraction must be in (0, 1] and ramp_chunks >= 1, got {ramp_fraction}, {ramp_chunks}")
        chunks = min(int(ramp_chunks), self.n_substeps)
        ramp = max(chunks, int(round(ramp_fraction * self.n_substeps)))
        ends = [int(round(ramp * i / chunks)) for i in range(chunks + 1)]
        self._ramp_steps = np.diff(ends).tolist()  # sub-steps per ramp piece; the rest of the period settles
        self._settle_steps = self.n_substeps - ends[-1]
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
        reg = self.ik_damping**2 * np.eye(6)
        R_t = self.target_rot
        w = self.rot_weight
        lo, hi = self._limits[:, 0], self._limits[:, 1]
        J = np.empty((6, 7))
        err = np.empty(6)
        for _ in range(self.ik_iters):
            d.qpos[self._qadr] = q
            mujoco.mj_kinematics(self.model, d)
            err[:3] = target - d.site_xpos[self._site]
            R = d.site_xmat[self._site].reshape(3, 3)
            # orientation error 0.5 * sum_i R[:, i] x R_t[:, i], written out (np.cross is slow for 3-vectors)
            a, b = R, R_t
            err[3] = 0.5 * w * (a[1] @ b[2] - a[2] @ b[1])
            err[4] = 0.5 * w * (a[2] @ b[0] - a[0] @ b[2])
            err[5] = 0.5 * w * (a[0] @ b[1] - a[1] @ b[0])
            if err[:3] @ err[:3] < self.ik_tol**2 and err[3:] @ err[3:] < (w * 5 * self.ik_tol) ** 2:
                break
            mujoco.mj_comPos(self.model, d)
            mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self._site)
            J[:3] = self._jacp[:, self._vadr]
            J[3:] = w * self._jacr[:, self._vadr]
            JJt = J @ J.T + reg
            # null space: drift towards the ready posture without disturbing the task
            v = 0.1 * (panda_lib.HOME_QPOS - q)
            dq = J.T @ np.linalg.solve(JJt, err - J @ v) + v
            q = np.minimum(np.maximum(q + dq, lo), hi)
        return q

    def move(self, target) -> np.ndarray:
        """One control period: ramp the servo targets to ``target``'s joint angles, then let them settle.

        A step change of the servo targets would whip the tip at several m/s for the first few sub-steps (the
        servos' time constant is 50 ms for a 333 ms period) and fling any object it touches off the table; a
        linear ramp over ``ramp_fraction`` of the period in ``ramp_chunks`` pieces keeps the tip speed near
        ``distance / (ramp_fraction * control_dt)`` at a cost of a few ``mj_step`` calls per period.
        """
        ctrl = self.scene.physics.data.ctrl
        act = self.scene._arm_act
        q0 = np.array(ctrl[act], dtype=np.float64)
        target = self.clamp(target)
        q1 = self.ik(target)
        k = len(self._ramp_steps)
        for i, n in enumerate(self._ramp_steps, start=1):
            ctrl[act] = q0 + (q1 - q0) * (i / k)
            self.scene.step(n)
        self.scene.step(self._settle_steps)
        return target

    def reset_to(self, target) -> np.ndarray:
        """Place the arm at rest with its tip at ``target`` (joint angles from IK; used at episode reset)."""
        target = self.clamp(target)
        q = self.ik(target, panda_lib.HOME_QPOS)
        self.scene.set_robot_qpos(q)
        return q

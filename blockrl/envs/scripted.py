"""A hand-written pushing policy from ground-truth positions: proof that the task is solvable within the horizon,
a reference success rate for RL, and a source of demonstrations.

It pushes the first object not yet at its goal: go to a point behind it on the goal line (side-stepping if the
straight path would hit the object), then push along the line at half speed, correcting the sideways drift.
It works on unbatched and batched tensordicts (``env.rollout(T, ScriptedPusher())``), on the keys
``object_pos``, ``desired_goal`` and ``ee_pos`` of :class:`~blockrl.envs.env.FrankaPushEnv`.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * ab)))


class ScriptedPusher(TensorDictModuleBase):
    """Scripted EE-delta actions ``[*, 3]`` in [-1, 1] for the push task.

    Args:
        action_scale: metres per unit action (the env's ``action_scale``).
        standoff: distance (m) behind the object's centre where a push starts (object half-extent + pusher).
        done_radius: an object closer than this to its goal is left alone (below the success radius).
        push_speed: action magnitude cap while in contact (full speed knocks objects away).
        noise: Gaussian action noise sigma (clipped to [-1, 1]) from torch's global RNG, for varied
            demonstrations (``rl.demo_episodes``); 0 is deterministic.
    """

    in_keys = ["object_pos", "desired_goal", "ee_pos"]
    out_keys = ["action"]

    def __init__(self, action_scale: float = 0.125, standoff: float = 0.045, done_radius: float = 0.015,
                 push_speed: float = 0.5, noise: float = 0.0) -> None:
        super().__init__()
        self.noise = float(noise)
        self.action_scale, self.standoff = float(action_scale), float(standoff)
        self.done_radius, self.push_speed = float(done_radius), float(push_speed)

    def act(self, object_xy: np.ndarray, goal_xy: np.ndarray, ee: np.ndarray) -> np.ndarray:
        """One action for one env: ``object_xy [K,2]``, ``goal_xy [K,2]``, ``ee [3]``."""
        todo = np.nonzero(np.linalg.norm(goal_xy - object_xy, axis=-1) > self.done_radius)[0]
        action = np.zeros(3)
        action[2] = -1.0  # stay low: z is clamped to the pushing height
        if len(todo) == 0:
            return action
        obj, goal, tip = object_xy[todo[0]], goal_xy[todo[0]], ee[:2]
        d = goal - obj
        u = d / max(float(np.linalg.norm(d)), 1e-9)
        start = obj - u * self.standoff
        rel = tip - obj
        along = float(rel @ u)
        perp = rel - along * u
        speed = 1.0
        if along < -0.5 * self.standoff and np.linalg.norm(perp) < 0.015:  # behind it and on the line: push
            end = goal - u * self.standoff  # where the tip stands when the object's centre is at the goal
            step = end - tip
            step *= min(1.0, 0.05 / max(float(np.linalg.norm(step)), 1e-9))
            target, speed = tip + step - perp, self.push_speed
        elif _segment_distance(obj, tip, start) < 0.04:  # the way behind it crosses the object: go round
            side = np.array([-u[1], u[0]])
            s = np.sign(perp @ side)
            target = obj + side * (s if s != 0 else 1.0) * 0.07 - u * self.standoff
        else:
            target = start
        action[:2] = np.clip((target - tip) / self.action_scale, -speed, speed)
        return action

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        obj = td.get("object_pos")[..., :2].detach().cpu().numpy()
        goal = td.get("desired_goal").detach().cpu().numpy()
        ee = td.get("ee_pos").detach().cpu().numpy()
        lead = ee.shape[:-1]
        flat = [self.act(o, g, e) for o, g, e in zip(obj.reshape(-1, *obj.shape[-2:]),
                                                     goal.reshape(-1, *goal.shape[-2:]), ee.reshape(-1, 3))]
        action = torch.as_tensor(np.stack(flat).reshape(*lead, 3), dtype=torch.float32)
        if self.noise > 0:
            action = (action + self.noise * torch.randn_like(action)).clamp(-1.0, 1.0)
        td.set("action", action)
        return td

"""Exploration for TD3 + HER on push: Gaussian action noise plus epsilon-greedy uniform actions, both decayed linearly
to a fraction between two episode counts (ECRL's schedule), and uniform actions during warm-up.

Why not TorchRL's ``AdditiveGaussianModule`` / ``Collector(init_random_frames=...)``: the former anneals by frames and
has no epsilon-uniform branch, the latter counts warm-up in frames and draws its actions from the env's spec; ECRL's
schedule is counted in episodes and both would change the seeded action stream of every existing run.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


class ExplorationPolicy(TensorDictModuleBase):
    """Actor + Gaussian action noise (``sigma``) + epsilon-greedy uniform actions; ``random=True`` in warm-up."""

    def __init__(self, actor, action_dim: int = 3, sigma: float = 0.2, epsilon: float = 0.3) -> None:
        super().__init__()
        self.actor = actor
        self.in_keys = list(actor.in_keys)
        self.out_keys = ["action"]
        self.action_dim = action_dim
        self.sigma, self.epsilon, self.random = float(sigma), float(epsilon), False

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        shape = (*td.batch_size, self.action_dim)
        uniform = torch.rand(shape) * 2 - 1
        if self.random:
            action = uniform
        else:
            with torch.no_grad():
                action = self.actor(td.select(*self.in_keys).clone(False)).get("action")
            action = (action + self.sigma * torch.randn_like(action)).clamp(-1, 1)
            pick = torch.rand(td.batch_size) < self.epsilon
            action = torch.where(pick[..., None], uniform.to(action), action)
        td.set("action", action)
        return td


def linear_decay(init: float, episodes: int, start: int, end: int, final_fraction: float) -> float:
    """ECRL schedule: ``init`` until ``start`` episodes, then linearly to ``final_fraction * init`` at ``end``."""
    if episodes <= start or end <= start:
        return init if episodes <= start else init * final_fraction
    frac = min(1.0, (episodes - start) / (end - start))
    return init * (1.0 - (1.0 - final_fraction) * frac)


class ExplorationSchedule:
    """Sets an :class:`ExplorationPolicy`'s noise, epsilon and warm-up flag from the episode count.

    ``decay`` is ``rl.decay``: ``final_fraction``, ``epoch_episodes`` and ``start_epochs`` / ``end_epochs`` (null:
    ECRL's 10 * K and 10 * (K + 1) epochs for K objects)."""

    def __init__(self, sigma: float, epsilon: float, warmup_episodes: int, decay: dict, num_objects: int) -> None:
        decay = decay or {}
        epoch = int(decay.get("epoch_episodes", 800))
        start = decay.get("start_epochs")
        end = decay.get("end_epochs")
        self.sigma, self.epsilon, self.warmup = float(sigma), float(epsilon), int(warmup_episodes)
        self.final = float(decay.get("final_fraction", 0.5))
        self.start = int(10 * num_objects if start is None else start) * epoch
        self.end = int(10 * (num_objects + 1) if end is None else end) * epoch

    def apply(self, explore: ExplorationPolicy, episodes: int) -> None:
        explore.sigma = linear_decay(self.sigma, episodes, self.start, self.end, self.final)
        explore.epsilon = linear_decay(self.epsilon, episodes, self.start, self.end, self.final)
        explore.random = episodes < self.warmup


class DevicePolicy(TensorDictModuleBase):
    """Acts with a policy that lives on ``device`` (``blockrl-train device=cuda``) on env tensordicts that stay on
    the CPU: the inputs travel to the device, the outputs come back."""

    def __init__(self, policy, device: torch.device) -> None:
        super().__init__()
        self.policy, self.device = policy, torch.device(device)
        self.in_keys, self.out_keys = list(policy.in_keys), list(policy.out_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        home = td.get(self.in_keys[0]).device
        out = self.policy(td.select(*self.in_keys).to(self.device))
        for key in self.out_keys:
            td.set(key, out.get(key).to(home))
        return td

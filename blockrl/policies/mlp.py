"""MLP baseline for unstructured latents: flattened agent + object slots of the state and the goal (+ action)."""
from __future__ import annotations

import torch

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import SlotNet, mlp, select_slots


class MLPNet(SlotNet):
    """Not permutation invariant by design: the baseline the attention policies are compared against."""

    def __init__(
        self,
        layout: SlotLayout,
        action_dim: int = 3,
        critic: bool = False,
        mlp_hidden: int = 256,
        num_layers: int = 3,
    ) -> None:
        super().__init__(layout, action_dim, critic)
        used = layout.agent + layout.objects
        self.used_idx = tuple(used)
        in_dim = 2 * len(used) * layout.slot_dim + (action_dim if critic else 0)
        self.net = mlp(in_dim, mlp_hidden, 1 if critic else action_dim, num_layers)

    def _forward(self, slots, goal_slots, action):
        parts = [select_slots(slots, self.used_idx).flatten(-2), select_slots(goal_slots, self.used_idx).flatten(-2)]
        if self.critic:
            parts.append(action)
        return self.net(torch.cat(parts, dim=-1))

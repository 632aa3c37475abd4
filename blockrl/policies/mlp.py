"""MLP baseline for unstructured latents: flattened agent + object slots of the state and the goal (+ action)."""
from __future__ import annotations

import torch

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import SlotNet, mlp, select_slots


CRITIC_FORMS = ("flat", "per_object")


class MLPNet(SlotNet):
    """Not permutation invariant by design: the baseline the attention policies are compared against.

    ``critic_form="per_object"`` (a probe, not in the paper) makes the critic a mean over objects of one shared MLP
    on ``[agent, goal agent, object k, goal object k, action]``: each term sees one object, so the value of
    pushing one object cannot depend on where another one stands. Why: beside a distractor the flat critic's value
    moved ten times more with where the distractor stood (away from the tip, the object and its goal) than with
    the action, and a critic blind to the distractor learned (README > RL that learns).
    """

    def __init__(
        self,
        layout: SlotLayout,
        action_dim: int = 3,
        critic: bool = False,
        mlp_hidden: int = 256,
        num_layers: int = 3,
        critic_form: str = "flat",
    ) -> None:
        super().__init__(layout, action_dim, critic)
        if critic_form not in CRITIC_FORMS:
            raise ValueError(f"policy.critic_form={critic_form!r} is not allowed; use one of {list(CRITIC_FORMS)}")
        self.per_object = critic and critic_form == "per_object"
        used = layout.agent + (layout.objects[:1] if self.per_object else layout.objects)
        self.used_idx = tuple(used)
        in_dim = 2 * len(used) * layout.slot_dim + (action_dim if critic else 0)
        self.net = mlp(in_dim, mlp_hidden, 1 if critic else action_dim, num_layers)

    def _forward(self, slots, goal_slots, action):
        if self.per_object:
            k = len(self.object_idx)
            agents = torch.cat([self.agents(slots).flatten(-2), self.agents(goal_slots).flatten(-2)], -1)
            per_object = torch.cat([
                agents.unsqueeze(-2).expand(-1, k, -1), self.objects(slots), self.objects(goal_slots),
                action.unsqueeze(-2).expand(-1, k, -1)], dim=-1)
            return self.net(per_object).mean(-2)
        parts = [select_slots(slots, self.used_idx).flatten(-2), select_slots(goal_slots, self.used_idx).flatten(-2)]
        if self.critic:
            parts.append(action)
        return self.net(torch.cat(parts, dim=-1))

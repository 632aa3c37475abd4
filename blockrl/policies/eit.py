"""Entity Interaction Transformer (EIT, Haramati et al. 2024 / ECRL): the paper's attention baseline.

Entities are the agent and object slots (background dropped, indices from the ``SlotLayout``). Current and
goal entities get separate linear projections; pre-LN blocks self-attention -> cross-attention to the goal
entities -> self-attention; a learned query token pools the entities; an MLP gives the action (tanh) or Q.
The critic prepends the action (through a small MLP) as an extra entity and pools with two queries, the
learned token and the processed action token, as ECRL does. No positional encoding over entities, so the
output is invariant to permuting object slots (and, independently, goal slots).
"""
from __future__ import annotations

import torch
from torch import nn

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import AttentionBlock, QueryPool, SlotNet, mlp, select_slots


class EITNet(SlotNet):
    def __init__(
        self,
        layout: SlotLayout,
        action_dim: int = 3,
        critic: bool = False,
        embed_dim: int = 64,
        num_heads: int = 8,
        mlp_hidden: int = 256,
        head_layers: int = 3,
    ) -> None:
        super().__init__(layout, action_dim, critic)
        self.entity_idx = tuple(layout.agent + layout.objects)
        d = layout.slot_dim
        self.entity_proj = nn.Linear(d, embed_dim)
        self.goal_proj = nn.Linear(d, embed_dim)
        self.self_attn1 = AttentionBlock(embed_dim, num_heads, mlp_hidden)
        self.cross_attn = AttentionBlock(embed_dim, num_heads, mlp_hidden, cross=True)
        self.self_attn2 = AttentionBlock(embed_dim, num_heads, mlp_hidden)
        self.pool = QueryPool(embed_dim, num_heads, mlp_hidden, num_queries=1)
        if critic:
            self.action_proj = nn.Sequential(nn.Linear(action_dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, embed_dim))
        n_pooled = 2 if critic else 1
        self.head = mlp(n_pooled * embed_dim, mlp_hidden, 1 if critic else action_dim, head_layers)

    def _forward(self, slots, goal_slots, action):
        x = self.entity_proj(select_slots(slots, self.entity_idx))
        g = self.goal_proj(select_slots(goal_slots, self.entity_idx))
        if self.critic:
            x = torch.cat([self.action_proj(action).unsqueeze(-2), x], dim=-2)
        x = self.self_attn1(x)
        x = self.cross_attn(x, g)
        x = self.self_attn2(x)
        extra = x[..., :1, :] if self.critic else None
        return self.head(self.pool(x, extra))

"""Block Transformer policy (paper Sec. 2.2, Eq. 9-10, App. A.1).

1. Match current and goal object slots by Hungarian matching on their static blocks (position blocks excluded,
   from ``layout.position_blocks``), so goal object i is the one with current object i's attributes.
2. Block-wise cross-attention: each current object's M blocks (queries) attend to its matched goal object's M
   blocks (keys/values): ``H_n = CrossAttn(z_n^s, z_n^g)``; a learned query pools the M outputs:
   ``h_n = PoolAttn(H_n)`` (Eq. 9). Blocks get a learned block-index embedding (block m is the same attribute in
   every slot, and attention alone is blind to which block is which).
3. Self-attention over ``[h_1..h_K, agent slot(s) now, agent slot(s) at goal, (action token)]`` with learned
   type embeddings, then attention pooling with a query token and an MLP to the action (tanh) or Q (Eq. 10).
   The critic, as the EIT critic, also pools with its processed action token as a second query.
   ``slot_tokens="all"`` (the default) adds each current object slot and its matched goal slot as tokens of that
   stage (App. A.1's "the slots extracted from current and goal observations" read as every foreground slot, not
   only the agent's; ``"agents"`` is the narrower reading). Why it matters: ``h_n`` reaches the current object
   only through the cross-attention's residual, and in BT runs on 1-object push that path died: the trained
   actor's ``h_n`` moved 100x less with the current object's position than with its goal's (fresh: about equal),
   so the actor could not find the object.

Background slots are not used. Invariant to permuting current object slots, and (through the matching) to
permuting goal object slots independently, whenever the matching has a unique optimum.
"""
from __future__ import annotations

import torch
from torch import nn

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import AttentionBlock, QueryPool, SlotNet, mlp
from blockrl.policies.matching import MATCHERS, match_goal_objects

ACTION_ENCODERS = ("linear", "mlp")  # the critic's action token: the paper's linear projection, or EIT's MLP
SLOT_TOKENS = ("agents", "all")  # slots that join h_n in the self-attention: the agent's, or every foreground slot
# token types of the self-attention stage
_OBJECT, _AGENT_NOW, _AGENT_GOAL, _ACTION, _OBJECT_NOW, _OBJECT_GOAL = range(6)


def check_block_layout(layout: SlotLayout) -> None:
    """BT needs block-structured slots with at least one static block to match on."""
    if layout.num_blocks is None:
        raise ValueError(
            "the Block Transformer needs a block-structured SlotLayout (num_blocks=None here); use an encoder with "
            "blocks (encoder=blockslot or encoder=state) or policy=eit|mlp"
        )
    if not layout.static_blocks:
        raise ValueError(
            f"every block is a position block (position_blocks={layout.position_blocks} of {layout.num_blocks}); "
            "the Block Transformer matches objects on the static blocks and needs at least one"
        )


class BTNet(SlotNet):
    def __init__(
        self,
        layout: SlotLayout,
        action_dim: int = 3,
        critic: bool = False,
        embed_dim: int = 64,
        num_heads: int = 8,
        mlp_hidden: int = 256,
        head_layers: int = 3,
        self_layers: int = 1,
        matcher: str = "auto",
        action_encoder: str = "linear",
        slot_tokens: str = "all",
    ) -> None:
        check_block_layout(layout)
        super().__init__(layout, action_dim, critic)
        if matcher not in MATCHERS:
            raise ValueError(f"unknown matcher {matcher!r}; allowed values are {list(MATCHERS)}")
        if action_encoder not in ACTION_ENCODERS:
            raise ValueError(f"unknown action_encoder {action_encoder!r}; allowed values are {list(ACTION_ENCODERS)}")
        if slot_tokens not in SLOT_TOKENS:
            raise ValueError(f"unknown slot_tokens {slot_tokens!r}; allowed values are {list(SLOT_TOKENS)}")
        if self_layers < 1:
            raise ValueError(f"self_layers must be >= 1, got {self_layers}")
        self.matcher = matcher
        self.num_blocks = layout.num_blocks
        self.static_blocks = layout.static_blocks
        db, d = layout.block_dim, layout.slot_dim
        self.block_proj = nn.Linear(db, embed_dim)
        self.goal_block_proj = nn.Linear(db, embed_dim)
        self.block_embed = nn.Parameter(0.02 * torch.randn(layout.num_blocks, embed_dim))
        self.block_cross = AttentionBlock(embed_dim, num_heads, mlp_hidden, cross=True)
        self.block_pool = QueryPool(embed_dim, num_heads, mlp_hidden, num_queries=1)
        self.agent_proj = nn.Linear(d, embed_dim)
        self.slot_tokens = slot_tokens
        if slot_tokens == "all":
            self.object_proj = nn.Linear(d, embed_dim)
        self.type_embed = nn.Parameter(0.02 * torch.randn(6 if slot_tokens == "all" else 4, embed_dim))
        if critic:  # App. A.1: "linearly projected action"; "mlp" is EIT's action MLP
            self.action_proj = (nn.Linear(action_dim, embed_dim) if action_encoder == "linear" else
                                nn.Sequential(nn.Linear(action_dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, embed_dim)))
        self.self_attn = nn.ModuleList(AttentionBlock(embed_dim, num_heads, mlp_hidden) for _ in range(self_layers))
        self.pool = QueryPool(embed_dim, num_heads, mlp_hidden, num_queries=1)
        self.head = mlp((2 if critic else 1) * embed_dim, mlp_hidden, 1 if critic else action_dim, head_layers)

    def matched_objects(self, slots: torch.Tensor, goal_slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Current object slots and the goal object slots matched to them (step 1), both ``[B, K, D]``."""
        cur = self.objects(slots)
        goal, _ = match_goal_objects(cur, self.objects(goal_slots), self.static_blocks, self.num_blocks, self.matcher)
        return cur, goal

    def object_features(self, slots: torch.Tensor, goal_slots: torch.Tensor) -> torch.Tensor:
        """Eq. 9: ``h_n`` for every current object, ``[B, K, E]``."""
        return self._block_features(*self.matched_objects(slots, goal_slots))

    def _block_features(self, cur: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        m = self.num_blocks
        q = self.block_proj(cur.unflatten(-1, (m, -1))) + self.block_embed  # [B, K, M, E]
        kv = self.goal_block_proj(goal.unflatten(-1, (m, -1))) + self.block_embed
        return self.block_pool(self.block_cross(q, kv))  # [B, K, E]

    def _forward(self, slots, goal_slots, action):
        cur, goal = self.matched_objects(slots, goal_slots)
        tokens = [self._block_features(cur, goal) + self.type_embed[_OBJECT]]
        if self.slot_tokens == "all":
            tokens.append(self.object_proj(cur) + self.type_embed[_OBJECT_NOW])
            tokens.append(self.object_proj(goal) + self.type_embed[_OBJECT_GOAL])
        if self.agent_idx:
            tokens.append(self.agent_proj(self.agents(slots)) + self.type_embed[_AGENT_NOW])
            tokens.append(self.agent_proj(self.agents(goal_slots)) + self.type_embed[_AGENT_GOAL])
        if self.critic:
            tokens.append((self.action_proj(action) + self.type_embed[_ACTION]).unsqueeze(-2))
        x = torch.cat(tokens, dim=-2)
        for block in self.self_attn:
            x = block(x)
        extra = x[..., -1:, :] if self.critic else None
        return self.head(self.pool(x, extra))

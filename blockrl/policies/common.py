"""Shared pieces of the attention policies: pre-LN attention blocks, query pooling, MLP heads, slot checks.

Every network here takes any number of leading batch dims (``[*, N, D]``) and works under ``torch.func.vmap``
(TorchRL's ``TD3Loss`` vmaps the critic over its twin parameter sets unless ``deactivate_vmap=True``).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from blockrl.encoders.layout import SlotLayout

# TensorDict keys every actor and critic reads and writes: actors (slots, goal_slots) -> action,
# critics (slots, goal_slots, action) -> state_action_value.
SLOTS_KEY = "slots"
GOAL_SLOTS_KEY = "goal_slots"
ACTION_KEY = "action"
STATE_ACTION_VALUE_KEY = "state_action_value"


def mlp(in_dim: int, hidden: int, out_dim: int, num_layers: int) -> nn.Sequential:
    """``num_layers`` hidden ReLU layers of width ``hidden`` then a linear output (ECRL's output MLP: 3 layers)."""
    if num_layers < 0:
        raise ValueError(f"mlp num_layers must be >= 0, got {num_layers}")
    layers: list[nn.Module] = []
    d = in_dim
    for _ in range(num_layers):
        layers += [nn.Linear(d, hidden), nn.ReLU()]
        d = hidden
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


#: up to this many keys, attention is written out as broadcast products (see MultiHeadAttention)
SMALL_ATTENTION_KEYS = 4


class MultiHeadAttention(nn.Module):
    """Multi-head attention on ``[..., T, E]`` queries and ``[..., S, E]`` keys/values.

    The policies attend over a handful of entities (2-6 tokens). For up to :data:`SMALL_ATTENTION_KEYS` keys the
    scores and the weighted sum are written out as broadcast products in the ``[..., T, h, e]`` layout the
    projections produce: SDPA's fused CPU kernel loops over every (batch, head) pair and needs the heads moved
    in front and back, which at a batch of 256 costs more than the arithmetic (benchmarks/rl_update_levers.py;
    docs/results/2026-12-16-rl-update-cost.md). From 5 keys on, ``F.scaled_dot_product_attention``.
    """

    def __init__(self, embed_dim: int, num_heads: int) -> None:
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim {embed_dim} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        self.q = nn.Linear(embed_dim, embed_dim)
        self.kv = nn.Linear(embed_dim, 2 * embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        h, e = self.num_heads, self.head_dim
        if c.shape[-2] <= SMALL_ATTENTION_KEYS:
            q = self.q(x).unflatten(-1, (h, e))  # [..., T, h, e]
            k, v = self.kv(c).unflatten(-1, (2, h, e)).unbind(-3)  # [..., S, h, e]
            scores = (q.unsqueeze(-3) * k.unsqueeze(-4)).sum(-1) * e**-0.5  # [..., T, S, h]
            y = (scores.softmax(-2).unsqueeze(-1) * v.unsqueeze(-4)).sum(-3)  # [..., T, h, e]
            return self.out(y.flatten(-2))
        q = self.q(x).unflatten(-1, (h, -1)).transpose(-3, -2)  # [..., h, T, e]
        k, v = self.kv(c).unflatten(-1, (2 * h, -1)).transpose(-3, -2).chunk(2, dim=-3)
        if q.dim() != 4:  # SDPA's fused CPU kernel takes [B, h, T, e]; other ranks fall back to a slow path
            lead = q.shape[:-3]
            y = F.scaled_dot_product_attention(q.flatten(0, -4), k.flatten(0, -4), v.flatten(0, -4))
            y = y.unflatten(0, lead)
        else:
            y = F.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(-3, -2).flatten(-2))


class AttentionBlock(nn.Module):
    """Pre-LN transformer block: ``x + Attn(LN x, LN c)`` then ``x + MLP(LN x)``; self-attention when ``c`` is None."""

    def __init__(self, embed_dim: int, num_heads: int, mlp_hidden: int, cross: bool = False) -> None:
        super().__init__()
        self.cross = cross
        self.ln_x = nn.LayerNorm(embed_dim)
        self.ln_c = nn.LayerNorm(embed_dim) if cross else None
        self.attn = MultiHeadAttention(embed_dim, num_heads)
        self.ln_mlp = nn.LayerNorm(embed_dim)
        self.mlp = nn.Sequential(nn.Linear(embed_dim, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, embed_dim))

    def forward(self, x: torch.Tensor, c: torch.Tensor | None = None) -> torch.Tensor:
        xn = self.ln_x(x)
        if self.cross:
            if c is None:
                raise ValueError("cross-attention block needs a context tensor")
            kv = self.ln_c(c)
        else:
            kv = xn
        x = x + self.attn(xn, kv)
        return x + self.mlp(self.ln_mlp(x))


class QueryPool(nn.Module):
    """Pools a token set into ``num_queries`` vectors by cross-attention from learned query tokens.

    ``extra_queries`` (``[..., Q', E]``, e.g. the critic's processed action token as in ECRL) are appended to the
    learned queries. Output ``[..., (num_queries + Q') * E]`` after a final LayerNorm and linear layer.
    """

    def __init__(self, embed_dim: int, num_heads: int, mlp_hidden: int, num_queries: int = 1) -> None:
        super().__init__()
        self.query = nn.Parameter(0.02 * torch.randn(num_queries, embed_dim))
        self.block = AttentionBlock(embed_dim, num_heads, mlp_hidden, cross=True)
        self.ln = nn.LayerNorm(embed_dim)
        self.out = nn.Linear(embed_dim, embed_dim)

    def forward(self, tokens: torch.Tensor, extra_queries: torch.Tensor | None = None) -> torch.Tensor:
        q = self.query.expand(*tokens.shape[:-2], *self.query.shape)
        if extra_queries is not None:
            q = torch.cat([q, extra_queries], dim=-2)
        return self.out(self.ln(self.block(q, tokens))).flatten(-2)


def check_slots(layout: SlotLayout, slots: torch.Tensor, name: str = SLOTS_KEY) -> None:
    """Raise a clear error when ``slots`` does not have the layout's ``[*, N, D]`` shape."""
    if slots.dim() < 2 or tuple(slots.shape[-2:]) != (layout.num_slots, layout.slot_dim):
        raise ValueError(
            f"{name} has shape {tuple(slots.shape)}, but the policy's SlotLayout expects [*, {layout.num_slots}, "
            f"{layout.slot_dim}] (num_slots={layout.num_slots}, slot_dim={layout.slot_dim})"
        )


def select_slots(x: torch.Tensor, idx: tuple[int, ...]) -> torch.Tensor:
    """``x[..., idx, :]`` (slots, or blocks of unflattened slots): a view for a contiguous run, else ``index_select``.

    Indices stay Python tuples rather than module buffers, so TD3Loss's parameter TensorDicts (which it
    vmaps, copies and soft-updates) hold only float weights.
    """
    if idx and list(idx) == list(range(idx[0], idx[0] + len(idx))):
        return x[..., idx[0] : idx[0] + len(idx), :]
    return x.index_select(-2, torch.as_tensor(idx, dtype=torch.long, device=x.device))


def check_action(action: torch.Tensor, action_dim: int) -> None:
    if action.shape[-1:] != (action_dim,):
        raise ValueError(f"action has shape {tuple(action.shape)}, expected [*, {action_dim}]")


class SlotNet(nn.Module):
    """Base of the policy networks: reads slot roles from the layout and flattens batch dims.

    Subclasses implement ``_forward(slots [B,N,D], goal_slots [B,N,D], action [B,A] | None) -> [B, out]``.
    """

    def __init__(self, layout: SlotLayout, action_dim: int, critic: bool) -> None:
        super().__init__()
        if not isinstance(layout, SlotLayout):
            raise TypeError(f"layout must be a SlotLayout, got {type(layout).__name__}")
        if not layout.objects:
            raise ValueError(f"the policy needs at least one object slot; layout has objects=() ({layout})")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        self.layout = layout
        self.action_dim = action_dim
        self.critic = critic
        self.agent_idx = tuple(layout.agent)
        self.object_idx = tuple(layout.objects)
        self.hidden_idx: tuple[int, ...] = ()

    def see_objects(self, n: int | None, name: str = "n") -> "SlotNet":
        """See only the first ``n`` object slots (``None``: all); the others, state and goal, read as zeros.

        A probe (``policy.actor_objects`` / ``policy.critic_objects``): hides a distractor from one network of
        the pair while the other sees it. Applied after the slot normaliser, so a hidden slot is a constant input.
        """
        k = len(self.object_idx)
        if n is not None and not 0 <= int(n) <= k:
            raise ValueError(f"{name}={n}, but the layout has {k} object slots (use 0..{k} or null)")
        self.hidden_idx = () if n is None else self.object_idx[int(n):]
        return self

    def hide(self, slots: torch.Tensor) -> torch.Tensor:
        if not self.hidden_idx:
            return slots
        idx = torch.arange(slots.shape[-2], device=slots.device)
        hidden = (idx[:, None] == torch.tensor(self.hidden_idx, device=slots.device)).any(-1)
        return slots.masked_fill(hidden[:, None], 0.0)

    def agents(self, slots: torch.Tensor) -> torch.Tensor:
        return select_slots(slots, self.agent_idx)

    def objects(self, slots: torch.Tensor) -> torch.Tensor:
        return select_slots(slots, self.object_idx)

    def forward(self, slots: torch.Tensor, goal_slots: torch.Tensor, action: torch.Tensor | None = None):
        check_slots(self.layout, slots, SLOTS_KEY)
        check_slots(self.layout, goal_slots, GOAL_SLOTS_KEY)
        lead = torch.broadcast_shapes(slots.shape[:-2], goal_slots.shape[:-2])
        n, d = slots.shape[-2:]
        slots = slots.expand(*lead, n, d).reshape(-1, n, d)
        goal_slots = goal_slots.expand(*lead, n, d).reshape(-1, n, d)
        if self.critic:
            if action is None:
                raise ValueError("the critic needs an action")
            check_action(action, self.action_dim)
            action = action.expand(*lead, self.action_dim).reshape(-1, self.action_dim)
        out = self._forward(self.hide(slots), self.hide(goal_slots), action)
        if not self.critic:
            out = torch.tanh(out)
        return out.reshape(*lead, out.shape[-1])

    def _forward(self, slots, goal_slots, action):  # pragma: no cover - abstract
        raise NotImplementedError

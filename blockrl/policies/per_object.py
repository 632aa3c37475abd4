"""``policy.critic_form=per_object``: a critic that is a mean of one shared network's value per object.

Not in the paper (a probe of why 2-object push did not learn; docs/rl-defaults.md has what it measured). The reward
of Eq. 11 is a mean over objects, so Q splits into one term per object wherever the objects do not touch each other.
Each term here is the policy's own critic network (EIT, BT or MLP) on a one-object scene,
``[agent slots, object k]`` now and at the goal, with the action: the value of pushing object k cannot depend on
where another object stands. Why: beside a distractor, the flat critics' values moved several times more with where
the distractor stood, away from the tip, the object and its goal, than with the action
(``benchmarks/critic_nuisance.py``), and critics blind to the distractor learned.

Goal object k is the goal slot matched to current object k on the static blocks (the Block Transformer's
Hungarian matching, ``policies/matching.py``) when the layout has blocks, and goal slot k otherwise.
What it gives up: object-object interactions (pushing one object into another) are seen by no term.

``per_object_static="zero"`` (``policy.per_object_static``) zeroes each term's object and goal-object static blocks
(after matching, so after the slot normaliser: 0 is the feature mean). Why: with ``encoder.identity=index`` those
blocks hold the object's index, so with ``keep`` the shared term can still be a different function for object 1
and object 2, and a 1-object run's critic (which only ever saw index 1) is a good term for object 1 only. With
``zero`` every object gets literally the same one-object value function, each term learns from every object's
pushes, and a 1-object critic fits every term. With learned or ``identity=factors`` slots the static blocks carry
attributes (shape, size, colour), so ``zero`` also hides those from the critic.
"""
from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import SlotNet
from blockrl.policies.matching import match_goal_objects

CRITIC_FORMS = ("flat", "per_object")
PER_OBJECT_STATIC = ("keep", "zero")


def check_per_object_static(value: str) -> str:
    """``policy.per_object_static`` must be one of :data:`PER_OBJECT_STATIC` (the factory checks at config time)."""
    if value not in PER_OBJECT_STATIC:
        raise ValueError(f"policy.per_object_static={value!r} is not allowed; use one of {list(PER_OBJECT_STATIC)}")
    return value


def one_object_layout(layout: SlotLayout) -> SlotLayout:
    """``[agent slots..., one object]``: the scene each per-object term sees (no background)."""
    a = len(layout.agent)
    return SlotLayout(num_slots=a + 1, slot_dim=layout.slot_dim, background=(), agent=tuple(range(a)), objects=(a,),
                      num_blocks=layout.num_blocks, position_blocks=layout.position_blocks)


class PerObjectCritic(SlotNet):
    """``Q(s, g, a) = mean_k Q_1(agents, object k, goal object k, a)`` with ``Q_1 = build(one_object_layout)``."""

    def __init__(self, layout: SlotLayout, build: Callable[[SlotLayout], nn.Module], action_dim: int = 3,
                 matcher: str = "auto", static: str = "keep") -> None:
        super().__init__(layout, action_dim, critic=True)
        check_per_object_static(static)
        self.match = bool(layout.num_blocks and layout.static_blocks)
        if static == "zero" and not self.match:
            raise ValueError("policy.per_object_static=zero needs a slot layout with static blocks; this one has "
                             f"num_blocks={layout.num_blocks}, position_blocks={layout.position_blocks}")
        self.term = build(one_object_layout(layout))
        self.matcher = matcher
        bd = layout.block_dim
        # feature indices a term does not see (a plain tuple, not a buffer: TD3Loss would make a buffer a parameter)
        self.hidden = tuple(i for blk in layout.static_blocks for i in range(blk * bd, (blk + 1) * bd)) \
            if static == "zero" else ()

    def _forward(self, slots, goal_slots, action):
        cur, goal = self.objects(slots), self.objects(goal_slots)  # [B, K, D]
        if self.match:
            goal, _ = match_goal_objects(cur, goal, self.layout.static_blocks, self.layout.num_blocks, self.matcher)
        if self.hidden:
            idx = torch.tensor(self.hidden, device=cur.device)
            cur, goal = cur.index_fill(-1, idx, 0.0), goal.index_fill(-1, idx, 0.0)
        b, k, d = cur.shape
        agents, goal_agents = self.agents(slots), self.agents(goal_slots)  # [B, A, D]
        scene = lambda ag, obj: torch.cat([ag.unsqueeze(1).expand(b, k, *ag.shape[1:]), obj.unsqueeze(2)], 2)
        s1 = scene(agents, cur).reshape(b * k, -1, d)
        g1 = scene(goal_agents, goal).reshape(b * k, -1, d)
        q = self.term(s1, g1, action.unsqueeze(1).expand(b, k, action.shape[-1]).reshape(b * k, -1))
        return q.reshape(b, k).mean(-1, keepdim=True)

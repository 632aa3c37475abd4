"""blockrl.policies: goal-conditioned actor/critic networks on slots.

``policy=eit|bt|mlp`` instantiates a :class:`PolicyFactory`; ``factory.make_actor(layout)`` and
``factory.make_critic(layout)`` build ``TensorDictModule``s reading ``slots``/``goal_slots`` (and ``action``).
"""
from blockrl.policies.bt import BTNet, check_block_layout
from blockrl.policies.common import ACTION_KEY, GOAL_SLOTS_KEY, SLOTS_KEY, STATE_ACTION_VALUE_KEY
from blockrl.policies.eit import EITNet
from blockrl.policies.factory import (
    POLICIES,
    BTPolicy,
    EITPolicy,
    MLPPolicy,
    PolicyFactory,
    get_policy,
    make_actor,
    make_critic,
)
from blockrl.policies.matching import hungarian_match, match_goal_objects, matching_cost
from blockrl.policies.mlp import MLPNet
from blockrl.policies.per_object import PerObjectCritic

__all__ = [
    "ACTION_KEY", "GOAL_SLOTS_KEY", "SLOTS_KEY", "STATE_ACTION_VALUE_KEY",
    "POLICIES", "PolicyFactory", "EITPolicy", "BTPolicy", "MLPPolicy", "get_policy", "make_actor", "make_critic",
    "EITNet", "BTNet", "MLPNet", "PerObjectCritic", "check_block_layout", "hungarian_match", "match_goal_objects",
    "matching_cost",
]

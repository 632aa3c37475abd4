"""Policy factories: the Hydra-targetable registry of ``policy=eit|bt|mlp``.

A factory holds the hyperparameters (from ``conf/policy/*.yaml``); the ``SlotLayout`` arrives later, from the
encoder, so networks are built by ``factory.make_actor(layout)`` / ``factory.make_critic(layout)``. Both return
``TensorDictModule``s on the keys of :mod:`blockrl.policies.common`: actors ``(slots, goal_slots) -> action`` in
[-1, 1], critics ``(slots, goal_slots, action) -> state_action_value [*, 1]``. One critic is built;
``TD3Loss(num_qvalue_nets=2)`` makes the twins (independently re-initialised copies) itself.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

from tensordict.nn import TensorDictModule
from torch import nn

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.bt import ACTION_ENCODERS, SLOT_TOKENS, BTNet
from blockrl.policies.common import ACTION_KEY, GOAL_SLOTS_KEY, SLOTS_KEY, STATE_ACTION_VALUE_KEY
from blockrl.policies.eit import EITNet
from blockrl.policies.matching import MATCHERS
from blockrl.policies.mlp import MLPNet
from blockrl.policies.per_object import CRITIC_FORMS, PerObjectCritic, check_per_object_static


# fields that configure how the factory builds networks, not the networks' own arguments
FACTORY_ONLY = ("action_dim", "deactivate_vmap", "actor_objects", "critic_objects", "critic_form",
                "per_object_static", "critic", "critic_mlp_hidden")


@dataclass
class PolicyFactory:
    """Base: builds actor and critic networks for a layout. Subclasses set ``net_cls`` and their sizes."""

    action_dim: int = 3
    # Recommended for TD3Loss: vmap over SDPA has no batching rule, so a Python loop over the twins is faster.
    deactivate_vmap: bool = True
    # Probes, not in the paper: how many object slots the actor / the critic sees (null: all; see SlotNet.see_objects).
    actor_objects: int | None = None
    critic_objects: int | None = None
    # flat: the critic network over the whole scene (the paper); per_object: a mean of its value per object (a probe)
    critic_form: str = "flat"
    # per_object only: keep | zero each term's object static blocks (identity=index: the object's index tag)
    per_object_static: str = "keep"

    net_cls = None
    name = "base"

    def __post_init__(self) -> None:
        if self.critic_form not in CRITIC_FORMS:
            raise ValueError(f"policy.critic_form={self.critic_form!r} is not allowed; use one of {list(CRITIC_FORMS)}")
        check_per_object_static(self.per_object_static)

    def net_kwargs(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k not in FACTORY_ONLY}

    def build_net(self, layout: SlotLayout, critic: bool) -> nn.Module:
        if critic and getattr(self, "critic", self.name) != self.name:
            return self.other_critic(layout)
        build = lambda lay: self.net_cls(lay, action_dim=self.action_dim, critic=critic, **self.net_kwargs())
        per_object = critic and self.critic_form == "per_object"
        if per_object:
            net = PerObjectCritic(layout, build, self.action_dim, getattr(self, "matcher", "auto"),
                                  self.per_object_static)
        else:
            net = build(layout)
        key = "critic_objects" if critic else "actor_objects"
        return net.see_objects(getattr(self, key), name=f"policy.{key}")

    def other_critic(self, layout: SlotLayout) -> nn.Module:
        """``policy.critic``'s network beside this policy's actor, with this policy's critic form and probes:
        ``eit`` (EIT's critic at these sizes) or ``mlp`` (the flat MLP, ``critic_mlp_hidden`` wide)."""
        shared = dict(action_dim=self.action_dim, critic_objects=self.critic_objects, critic_form=self.critic_form,
                      per_object_static=self.per_object_static)
        if self.critic == "mlp":
            return MLPPolicy(mlp_hidden=self.critic_mlp_hidden, **shared).build_net(layout, critic=True)
        sizes = {f.name: getattr(self, f.name) for f in fields(EITPolicy) if f.name not in shared and hasattr(self, f.name)}
        return EITPolicy(**{**sizes, **shared, "critic": "eit"}).build_net(layout, critic=True)

    def check_critic(self, allowed: tuple[str, ...]) -> None:
        if self.critic not in allowed:
            raise ValueError(f"policy.critic={self.critic!r} is not allowed for policy={self.name}; use one of "
                             f"{list(allowed)}")

    def make_actor(self, layout: SlotLayout) -> TensorDictModule:
        return TensorDictModule(self.build_net(layout, critic=False), in_keys=[SLOTS_KEY, GOAL_SLOTS_KEY], out_keys=[ACTION_KEY])

    def make_critic(self, layout: SlotLayout) -> TensorDictModule:
        return TensorDictModule(
            self.build_net(layout, critic=True),
            in_keys=[SLOTS_KEY, GOAL_SLOTS_KEY, ACTION_KEY],
            out_keys=[STATE_ACTION_VALUE_KEY],
        )


@dataclass
class EITPolicy(PolicyFactory):
    """ECRL's Entity Interaction Transformer (paper Table 6 / ECRL sizes: embed 64, 8 heads, MLP 256)."""

    embed_dim: int = 64
    num_heads: int = 8
    mlp_hidden: int = 256
    head_layers: int = 3
    critic: str = "eit"  # eit: the paper's; mlp: the flat MLP critic beside the EIT actor (not in the paper)
    critic_mlp_hidden: int = 256  # critic=mlp's width

    net_cls = EITNet
    name = "eit"

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_critic(EIT_CRITICS)


EIT_CRITICS = ("eit", "mlp")
BT_CRITICS = ("bt", "eit", "mlp")


@dataclass
class BTPolicy(PolicyFactory):
    """Block Transformer (paper Sec. 2.2); needs a block layout with position blocks known."""

    embed_dim: int = 64
    num_heads: int = 8
    mlp_hidden: int = 256
    head_layers: int = 3
    self_layers: int = 1
    matcher: str = "auto"
    action_encoder: str = "linear"
    critic: str = "bt"  # bt: the paper's BT critic; eit: EIT's critic on the same slots (the actor stays BT); mlp
    critic_mlp_hidden: int = 256  # critic=mlp's width
    slot_tokens: str = "all"  # all: h_n + agent + current/goal object slots in the self-attention; agents: no object slots

    net_cls = BTNet
    name = "bt"

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_critic(BT_CRITICS)
        if self.matcher not in MATCHERS:
            raise ValueError(f"policy.matcher={self.matcher!r} is not allowed; use one of {list(MATCHERS)}")
        if self.slot_tokens not in SLOT_TOKENS:
            raise ValueError(f"policy.slot_tokens={self.slot_tokens!r} is not allowed; use one of {list(SLOT_TOKENS)}")
        if self.action_encoder not in ACTION_ENCODERS:
            raise ValueError(f"policy.action_encoder={self.action_encoder!r} is not allowed; use one of "
                             f"{list(ACTION_ENCODERS)}")


@dataclass
class MLPPolicy(PolicyFactory):
    """Flattened slots -> MLP baseline."""

    mlp_hidden: int = 256
    num_layers: int = 3
    deactivate_vmap: bool = False  # plain MLPs vmap well

    net_cls = MLPNet
    name = "mlp"


POLICIES: dict[str, type[PolicyFactory]] = {"eit": EITPolicy, "bt": BTPolicy, "mlp": MLPPolicy}


def get_policy(spec="eit", **overrides) -> PolicyFactory:
    """A factory from a name (``eit|bt|mlp``), a ``PolicyFactory``, or a Hydra config mapping with ``_target_``."""
    if isinstance(spec, PolicyFactory):
        return type(spec)(**{**asdict(spec), **overrides}) if overrides else spec
    if isinstance(spec, str):
        if spec not in POLICIES:
            raise ValueError(f"unknown policy {spec!r}; allowed values are {sorted(POLICIES)}")
        cls = POLICIES[spec]
        allowed = {f.name for f in fields(cls)}
        bad = sorted(set(overrides) - allowed)
        if bad:
            raise ValueError(f"unknown option(s) {bad} for policy {spec!r}; allowed: {sorted(allowed)}")
        return cls(**overrides)
    if isinstance(spec, Mapping) or hasattr(spec, "_target_"):
        from hydra.utils import instantiate

        factory = instantiate(spec, **overrides)
        if not isinstance(factory, PolicyFactory):
            raise TypeError(f"policy config instantiated a {type(factory).__name__}, not a PolicyFactory")
        return factory
    raise TypeError(f"policy spec must be a name {sorted(POLICIES)}, a PolicyFactory or a config; got {type(spec).__name__}")


def make_actor(layout: SlotLayout, cfg="eit", **overrides) -> TensorDictModule:
    """``TensorDictModule (slots, goal_slots) -> action``; ``cfg`` as in :func:`get_policy`."""
    return get_policy(cfg, **overrides).make_actor(layout)


def make_critic(layout: SlotLayout, cfg="eit", **overrides) -> TensorDictModule:
    """``TensorDictModule (slots, goal_slots, action) -> state_action_value``; ``cfg`` as in :func:`get_policy`."""
    return get_policy(cfg, **overrides).make_critic(layout)

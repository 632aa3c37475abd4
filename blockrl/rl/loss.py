"""The TD3 objective of blockrl-train: TorchRL's ``TD3Loss`` with ECRL's two changes, the soft target update, Adam.

Private TorchRL names used here (TorchRL has no public equivalent; ``tests/test_torchrl_private.py`` pins them to the
installed version, so an upgrade that moves one fails there, not silently in training): see ``PRIVATE_TORCHRL``.
"""
from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators
from torchrl.objectives.utils import default_value_kwargs
from torchrl.objectives.value import TD0Estimator

# (class, attribute): why it is needed
PRIVATE_TORCHRL = {
    (TD3Loss, "_cached_detach_qvalue_network_params"): "the critics' detached parameters TD3Loss caches for its actor "
                                                       "loss, so that the actor step evaluates only the first critic",
    (TD3Loss, "_reduce_loss"): "TD3Loss's reduction (mean / sum / none) of a per-sample actor loss",
    (SoftUpdate, "_sources"): "the online parameters SoftUpdate follows",
    (SoftUpdate, "_targets"): "the target parameters SoftUpdate moves",
    (SoftUpdate, "_target_names"): "the loss attributes SoftUpdate reads before an update",
}
TARGET_UPDATES = ("step", "iteration")  # soft target update after every actor step, or once per collection round


class ClampedTD0Estimator(TD0Estimator):
    """TD(0) targets clamped to ``[low, high]`` (ECRL: the return range [-100, 0])."""

    def __init__(self, *, low: float, high: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.low, self.high = float(low), float(high)

    def value_estimate(self, tensordict, *args, **kwargs):
        return super().value_estimate(tensordict, *args, **kwargs).clamp(self.low, self.high)


class TD3HERLoss(TD3Loss):
    """``TD3Loss`` plus ECRL's two changes: ``action_l2 * mean(action^2)`` in the actor loss and target Q values
    clamped to ``target_value_range``; optionally Q-filtered behaviour cloning on demonstration rows.
    ``make_value_estimator`` must be called (TD(0) with the run's gamma)."""

    def __init__(self, *args, action_l2: float = 1.0, target_value_range=(-100.0, 0.0), bc_weight: float = 0.0,
                 bc_q_filter: bool = True, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.action_l2 = float(action_l2)
        self.bc_weight = float(bc_weight)
        self.bc_q_filter = bool(bc_q_filter)
        self.target_value_range = tuple(float(v) for v in target_value_range) if target_value_range else None

    def make_value_estimator(self, value_type=None, **hyperparams):
        """TD(0) with clamped targets when ``target_value_range`` is set (TorchRL's instance path), else TorchRL's."""
        if self.target_value_range is None or value_type not in (None, ValueEstimators.TD0):
            return super().make_value_estimator(value_type, **hyperparams)
        low, high = self.target_value_range
        kwargs = {**default_value_kwargs(ValueEstimators.TD0), **hyperparams}
        estimator = ClampedTD0Estimator(low=low, high=high, value_network=None, **kwargs)
        estimator.set_keys(value=self.tensor_keys.state_action_value, reward=self.tensor_keys.reward,
                           done=self.tensor_keys.done, terminated=self.tensor_keys.terminated)
        return super().make_value_estimator(estimator)

    def _detached_q(self, td) -> torch.Tensor:
        """``[B]`` values of ``td``'s action under the first critic (TD3's actor objective), gradients to the
        action only; evaluating the twin as well, as ``TD3Loss`` does, doubles the actor step's critic cost."""
        q_td = td.select(*self.qvalue_network.in_keys, strict=False)
        with self._cached_detach_qvalue_network_params[0].to_module(self.qvalue_network):
            q = self.qvalue_network(q_td)
        return q.get(self.tensor_keys.state_action_value).squeeze(-1)

    def actor_loss(self, tensordict) -> tuple[torch.Tensor, dict]:
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        action = td.get(self.tensor_keys.action)
        q = self._detached_q(td)
        penalty = action.pow(2).mean(-1)
        loss = self._reduce_loss(-q + self.action_l2 * penalty, tensordict=tensordict, weights=None)
        info = {"state_action_value_actor": q.detach(), "action_penalty": penalty.mean().detach()}
        demo = tensordict.get("demo", None)
        if self.bc_weight > 0 and demo is not None and bool(demo.any()):
            bc, kept = self._bc_loss(tensordict, action, q.detach(), demo.reshape(-1))
            loss = loss + self.bc_weight * bc
            info.update(bc_loss=bc.detach(), bc_kept=kept)
        return loss, info

    def _bc_loss(self, tensordict, action, q_actor, demo) -> tuple[torch.Tensor, torch.Tensor]:
        """Behaviour cloning on demonstration rows with Nair et al.'s (2018) Q filter (``bc_q_filter``): clone the
        demonstrated action only where the first critic rates it above the actor's own action."""
        keep = demo
        if self.bc_q_filter:
            with torch.no_grad():
                keep = demo & (self._detached_q(tensordict) > q_actor)
        err = (action - tensordict.get(self.tensor_keys.action)).pow(2).sum(-1)
        n_demo = demo.sum().clamp_min(1)
        return (err * keep).sum() / n_demo, keep.sum() / n_demo


class ForeachSoftUpdate(SoftUpdate):
    """``SoftUpdate`` with one ``torch._foreach_lerp_`` over every target tensor instead of one ``lerp_`` per
    tensor through TensorDict lookups (BT at scale=small on one CPU thread: 3.8 -> 1.5 ms per step). The lists are
    rebuilt each step, so parameters replaced by ``load_state_dict`` are still followed."""

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialised (init_()) before step()")
        for name in self._target_names:  # the same attribute access SoftUpdate.step makes before updating
            getattr(self.loss_module, name)
        sources, targets = [], []
        for key, param in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            target = self._targets.get(("target_" + key[0], *key[1:]))
            if target.requires_grad:
                raise RuntimeError("the target parameter is part of a graph.")
            sources.append(param.data)
            targets.append(target.data)
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


def flat_critic_as_term(key: str) -> str:
    """A flat critic's loss-state key as the key of a per-object critic's term (``PerObjectCritic.term``)."""
    for prefix in ("qvalue_network_params.module.", "target_qvalue_network_params.module."):
        if key.startswith(prefix):
            return prefix + "term." + key[len(prefix):]
    return key


def make_loss(actor, critic, action_spec, rl: dict, deactivate_vmap: bool) -> TD3HERLoss:
    """The run's TD3 + HER loss with its TD(0) estimator (``rl``: the ``rl`` section of ``conf/train.yaml``)."""
    loss = TD3HERLoss(
        actor, critic, action_spec=action_spec, num_qvalue_nets=2,
        policy_noise=float(rl["target_noise"]), noise_clip=float(rl["target_noise_clip"]),
        loss_function=rl["loss_function"], deactivate_vmap=bool(deactivate_vmap),
        action_l2=float(rl["action_l2"]), target_value_range=rl["target_value_range"],
        bc_weight=float(rl["bc_weight"] or 0.0), bc_q_filter=bool(rl["bc_q_filter"]),
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=float(rl["gamma"]))
    return loss


def compile_networks(loss: TD3Loss) -> None:
    """``torch.compile`` the loss's actor and critic networks in place (``nn.Module.compile``).

    The networks are a few dozen small kernels each; compiled, the layer norms, attention products and
    activations fuse and an update launches far fewer kernels. The modules stay the same objects, so the acting
    policy (the same actor) and the checkpoints (state dicts) are unchanged; TorchRL swaps the parameter sets in
    and out of the compiled modules as it does for eager ones. Each network compiles a graph per case (actor or
    critic, with or without gradients, update or acting batch), more than dynamo's default of 8 per function, after
    which it would run the rest eagerly: the limit is raised to 64. Donated buffers (a memory saving of
    AOTAutograd) are turned off: with them a compiled backward refuses ``retain_graph=True``, which the learning
    probes' input gradients need (``blockrl/rl/diagnostics.py``), and these networks' activations are small."""
    import torch._dynamo.config
    import torch._functorch.config

    torch._dynamo.config.recompile_limit = max(int(torch._dynamo.config.recompile_limit), 64)
    torch._functorch.config.donated_buffer = False
    for net in (loss.actor_network.module, loss.qvalue_network.module):
        net.compile()


def make_adam(params, lr: float, fused: bool = True) -> torch.optim.Adam:
    """Adam over a TD3Loss parameter TensorDict; ``fused`` (one kernel for all tensors, CPU and CUDA) is the
    cheaper step for the many small tensors of these networks."""
    return torch.optim.Adam(list(params.flatten_keys().values()), lr=lr, fused=bool(fused))

"""``blockrl-train``: goal-conditioned TD3 + HER on the frozen encoder's slots (paper Sec. 4.2, App. A.3).

    blockrl-train encoder=state policy=bt env.num_objects=1 scale=tiny frames=100000 out=runs/rl-state
    blockrl-train encoder=blockslot encoder.checkpoint=runs/enc/checkpoint.pt policy=bt out=runs/rl

Pieces (all TorchRL): envs batched with ``SerialEnv``/``ParallelEnv``, a ``StepCounter`` horizon (ECRL: 30/50/100
steps for 1/2/3 objects), the frozen encoder as :class:`~blockrl.encoders.transform.EncoderTransform`, a
``Collector`` gathering ``num_envs`` whole episodes per iteration (paper Table 6: 16), the HER buffer of
:mod:`blockrl.replay.her`, :class:`TD3HERLoss` (``TD3Loss`` plus ECRL's actor action penalty and target-Q
clamp), ``SoftUpdate``; exploration is Gaussian action noise plus epsilon-greedy uniform actions, both decayed
linearly to half between two episode counts as in ECRL. Optional pieces that make 1-object push learn at
``scale=small`` (README > RL that learns): a running slot normaliser (``rl.normalize_slots``), batches drawn partly
from episodes that moved an object (``rl.moved_fraction``). Every collection round logs the learning instruments
of :mod:`blockrl.rl.diagnostics`. ``device=cuda`` puts the encoder, replay and updates on the GPU.

Resume is exact (``resume=true``): the envs are re-seeded at the start of every collection iteration (each
iteration collects whole episodes), and checkpoints hold networks, targets, optimisers, replay, RNG states and
counters. ``out/checkpoint.pt`` (+ ``out/replay-<frames>.pt``) are written atomically; a non-finite loss stops the
run with a message and leaves the last good checkpoint untouched. ``out/best.pt`` holds the networks at the best
evaluation so far (TD3 can lose a good policy later on).
"""
from __future__ import annotations

import functools
import math
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from blockrl.encoders.transform import EncoderTransform, encoder_kind
from blockrl.policies.normalizer import NormalizedActor, SlotNormalizer
from blockrl.replay.augment import check_shuffle_tags, permute_object_tags
from blockrl.replay.her import DEFAULT_KEYS, HERReplayBuffer
from blockrl.rl.diagnostics import MOVED_M, actor_critic_probe, done_object_probe, moved_share
from blockrl.utils.io import resolve_device

ECRL_HORIZON = {1: 30, 2: 50, 3: 100}
BEST = "best.pt"  # the weights at the best evaluation success (Trainer.save_best)
INIT_NORMALIZER = ("all", "varied", "none")  # init_from: which of the source's normaliser statistics to carry
TARGET_UPDATES = ("step", "iteration")  # soft target update after every actor step, or once per collection round
SLOT_KEYS = ("slots", "goal_slots", ("next", "slots"), ("next", "goal_slots"))


# ---------------------------------------------------------------------------------------------- config helpers
def per_objects(value, num_objects: int, name: str):
    """Config values may be one number or a list indexed by object count (ECRL's per-K settings)."""
    if isinstance(value, (list, tuple)) or (hasattr(value, "__len__") and not isinstance(value, str)):
        value = list(value)
        if not 1 <= num_objects <= len(value):
            raise ValueError(f"{name}={value} has no entry for {num_objects} objects")
        return value[num_objects - 1]
    return value


def horizon_for(rl_cfg, num_objects: int, env_horizon=None) -> int:
    """``rl.horizon``, else the env config's ``horizon``, else ECRL's 30/50/100 steps for 1/2/3 objects."""
    h = rl_cfg.get("horizon")
    h = env_horizon if h is None else h
    if h is None:
        if num_objects not in ECRL_HORIZON:
            raise ValueError(f"no ECRL horizon for {num_objects} objects; set rl.horizon=T")
        return ECRL_HORIZON[num_objects]
    return int(per_objects(h, num_objects, "rl.horizon"))


def to_container(cfg) -> dict:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True) if not isinstance(cfg, dict) else cfg


# ---------------------------------------------------------------------------------------------- building blocks
def build_encoder(enc_cfg: dict):
    """The frozen encoder: ``encoder.checkpoint=PATH`` loads a SceneModel; otherwise the config is instantiated
    (``encoder=state``)."""
    enc_cfg = dict(enc_cfg)
    ckpt = enc_cfg.get("checkpoint")
    if ckpt:
        from blockrl.encoders.scene_model import load_scene_model

        return load_scene_model(ckpt)
    if "_target_" not in enc_cfg:
        raise ValueError("encoder config needs _target_ (encoder=state) or encoder.checkpoint=PATH")
    if "StateEncoder" not in str(enc_cfg["_target_"]):
        raise ValueError(f"encoder={enc_cfg['_target_']} is an image encoder: pass encoder.checkpoint=PATH of a "
                         "pretrained scene model (blockrl-pretrain), or use encoder=state")
    from hydra.utils import instantiate

    return instantiate({k: v for k, v in enc_cfg.items() if k != "checkpoint"})


def _make_one_env(env_cfg: dict, horizon: int, seed: int, overrides: dict) -> TransformedEnv:
    from hydra.utils import instantiate

    cfg = {**env_cfg, **overrides, "seed": seed}
    return TransformedEnv(instantiate(cfg), StepCounter(max_steps=horizon))


def make_env(env_cfg: dict, encoder, *, num_envs: int, horizon: int, seed: int, parallel: bool = False,
             views=None, drop_images: bool = True, **env_overrides) -> TransformedEnv:
    """``TransformedEnv(SerialEnv|ParallelEnv(n, FrankaPushEnv + StepCounter), EncoderTransform)``.

    The encoder runs once on the batch in the main process (so it is never pickled); ``env_overrides`` (split,
    cameras, render, ...) go to every sub-env. State encoders get ``render=False`` unless told otherwise.
    """
    env_cfg = dict(env_cfg)
    if encoder_kind(encoder) == "state":
        env_overrides.setdefault("render", False)
    elif drop_images:  # segmentation is an extra render pass per step that nothing downstream reads
        env_overrides.setdefault("segmentation", False)
    fns = [functools.partial(_make_one_env, env_cfg, horizon, seed + i, env_overrides) for i in range(num_envs)]
    batched = (ParallelEnv if parallel and num_envs > 1 else SerialEnv)(num_envs, fns)
    drop = ("pixels", "goal_pixels", "segmentation") if drop_images else ()
    env = TransformedEnv(batched, EncoderTransform(encoder, views=views, drop_keys=drop))
    env.set_seed(seed)
    return env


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


class _ClampedEstimator(torch.nn.Module):
    """Wraps a TorchRL value estimator so that its targets are clamped (ECRL: to the return range [-100, 0])."""

    def __init__(self, estimator, low: float, high: float) -> None:
        super().__init__()
        self.estimator, self.low, self.high = estimator, float(low), float(high)

    def value_estimate(self, tensordict, *args, **kwargs):
        return self.estimator.value_estimate(tensordict, *args, **kwargs).clamp(self.low, self.high)

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(super().__getattr__("estimator"), name)


def flat_critic_as_term(key: str) -> str:
    """A flat critic's loss-state key as the key of a per-object critic's term (``PerObjectCritic.term``)."""
    for prefix in ("qvalue_network_params.module.", "target_qvalue_network_params.module."):
        if key.startswith(prefix):
            return prefix + "term." + key[len(prefix):]
    return key


class TD3HERLoss(TD3Loss):
    """``TD3Loss`` plus ECRL's two changes: ``action_l2 * mean(action^2)`` in the actor loss and target Q values
    clamped to ``target_value_range``. ``make_value_estimator`` must be called (TD(0) with the run's gamma)."""

    def __init__(self, *args, action_l2: float = 1.0, target_value_range=(-100.0, 0.0), bc_weight: float = 0.0,
                 bc_q_filter: bool = True, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.action_l2 = float(action_l2)
        self.bc_weight = float(bc_weight)
        self.bc_q_filter = bool(bc_q_filter)
        self.target_value_range = tuple(float(v) for v in target_value_range) if target_value_range else None

    def make_value_estimator(self, value_type=None, **hyperparams):
        super().make_value_estimator(value_type, **hyperparams)
        if self.target_value_range is not None:
            self._value_estimator = _ClampedEstimator(self._value_estimator, *self.target_value_range)
        return self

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


def make_adam(params, lr: float, fused: bool = True) -> torch.optim.Adam:
    """Adam over a TD3Loss parameter TensorDict; ``fused`` (one kernel for all tensors, CPU and CUDA) is the
    cheaper step for the many small tensors of these networks."""
    return torch.optim.Adam(list(params.flatten_keys().values()), lr=lr, fused=bool(fused))


def linear_decay(init: float, episodes: int, start: int, end: int, final_fraction: float) -> float:
    """ECRL schedule: ``init`` until ``start`` episodes, then linearly to ``final_fraction * init`` at ``end``."""
    if episodes <= start or end <= start:
        return init if episodes <= start else init * final_fraction
    frac = min(1.0, (episodes - start) / (end - start))
    return init * (1.0 - (1.0 - final_fraction) * frac)


# ---------------------------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate(env, actor, episodes: int, horizon: int, radius: float, seed: int,
             progress: bool = False) -> tuple[dict, TensorDictBase]:
    """Deterministic actor on ``episodes`` goals (in batches of the env's size); returns the five metrics
    (paper Eq. 12-16, :func:`blockrl.metrics.rl.episode_metrics`), with ``progress`` also what happened to each
    object (:func:`blockrl.metrics.rl.object_progress`), and the stacked rollouts."""
    from blockrl.metrics.rl import episode_metrics, object_progress

    n = env.batch_size[0]
    rolls = []
    for i in range(math.ceil(episodes / n)):
        env.set_seed(seed + 7919 * i)
        rolls.append(env.rollout(horizon, actor, break_when_any_done=False, auto_reset=True))
    td = torch.cat(rolls, 0)[:episodes]
    nxt = td.get("next")
    # an episode can end before the horizon (an object pushed off the table): score each env's first episode
    done = nxt["done"].reshape(td.shape).clone()
    done[:, -1] = True
    end = done.float().argmax(1)
    rows = torch.arange(td.shape[0])
    rewards = [nxt["reward"][i, : int(end[i]) + 1, 0] for i in range(td.shape[0])]
    final, desired = nxt["achieved_goal"][rows, end], nxt["desired_goal"][rows, end]
    metrics = episode_metrics(final, desired, rewards, radius)
    if progress:
        metrics.update(object_progress(td["achieved_goal"][:, 0], final, desired, threshold=MOVED_M))
    return metrics, td


# ---------------------------------------------------------------------------------------------- the trainer
class Trainer:
    """Everything one RL run holds; :meth:`run` trains to ``frames`` env steps, resuming from ``out`` if asked."""

    def __init__(self, cfg: dict, out: str | Path, encoder=None, policy_factory=None, logger=None) -> None:
        self.cfg = cfg
        self.out = Path(out)
        rl = cfg["rl"]
        self.rl = rl
        self.seed = int(cfg.get("seed", 0))
        torch.manual_seed(self.seed)
        np.random.seed(self.seed)
        random.seed(self.seed)
        # envs step on the CPU; the frozen encoder, the replay and the updates live on ``device``
        self.device = resolve_device(cfg.get("device") or "cpu")
        self.encoder = encoder if encoder is not None else build_encoder(cfg["encoder"])
        if isinstance(self.encoder, torch.nn.Module):
            self.encoder.to(self.device)
        self.layout = self.encoder.layout
        self.shuffle_tags = bool(rl.get("shuffle_tags", False))
        if self.shuffle_tags:
            check_shuffle_tags(self.encoder)
        env_cfg = dict(cfg["env"])
        self.num_objects = int(env_cfg.get("num_objects", 1))
        self.T = horizon_for(rl, self.num_objects, env_cfg.get("horizon"))
        self.num_envs = int(rl["num_envs"])
        self.frames = int(per_objects(cfg["frames"], self.num_objects, "frames"))
        self.radius = float(rl.get("success_radius", 0.04))
        self.views = rl.get("views")
        self.env_cfg = env_cfg
        self.action_scale = float(env_cfg.get("action_scale", 0.125))
        self.env = make_env(env_cfg, self.encoder, num_envs=self.num_envs, horizon=self.T, seed=self.seed,
                            parallel=bool(rl.get("parallel", False)), views=self.views, split="train")
        self.eval_T = int(rl.get("eval_horizon") or self.T)
        self.eval_env = None

        if policy_factory is None:
            from blockrl.policies import get_policy

            policy_factory = get_policy(cfg["policy"])
        self.policy_factory = policy_factory
        self.actor = policy_factory.make_actor(self.layout)
        critic = policy_factory.make_critic(self.layout)
        td0 = self.env.fake_tensordict()[0]
        self.actor(td0.select(*self.actor.in_keys).unsqueeze(0))  # materialise lazy modules, check keys
        self.loss = TD3HERLoss(
            self.actor, critic, action_spec=self.env.action_spec_unbatched, num_qvalue_nets=2,
            policy_noise=float(rl["target_noise"]), noise_clip=float(rl["target_noise_clip"]),
            loss_function=rl.get("loss_function", "l2"), deactivate_vmap=bool(policy_factory.deactivate_vmap),
            action_l2=float(rl["action_l2"]), target_value_range=rl.get("target_value_range"),
            bc_weight=float(rl.get("bc_weight") or 0.0), bc_q_filter=bool(rl.get("bc_q_filter", True)),
        )
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=float(rl["gamma"]))
        self.loss.to(self.device)
        self.target_updater = ForeachSoftUpdate(self.loss, tau=float(rl["tau"]))
        self.target_every = str(rl.get("target_update", "step"))
        if self.target_every not in TARGET_UPDATES:
            raise ValueError(f"rl.target_update={self.target_every!r}; allowed values are {list(TARGET_UPDATES)}")
        self.actor_optim = make_adam(self.loss.actor_network_params, float(rl["lr"]), rl.get("fused_adam", True))
        self.critic_optim = make_adam(self.loss.qvalue_network_params, float(rl["lr"]), rl.get("fused_adam", True))

        goal_fn, keys = None, list(DEFAULT_KEYS)
        goal_source = rl.get("her_goal_source") or ("encoder" if encoder_kind(self.encoder) == "state" else "future_slots")
        if goal_source == "encoder":
            keys += ["object_pos", "object_factors"]
            enc = self.encoder
            goal_fn = lambda s: enc.encode_goal(s["desired_goal"], s["object_factors"], s["object_pos"])  # noqa: E731
        for key in ("reward_objects", "her_relabel_objects"):  # fail at start-up, not at the first sample
            if (rl.get(key) or 0) > self.num_objects:
                raise ValueError(f"rl.{key}={rl[key]} but env.num_objects={self.num_objects}")
        buffer = functools.partial(HERReplayBuffer, max_episode_steps=self.T, her_ratio=float(rl["her_ratio"]),
                                   success_radius=self.radius, goal_source=goal_source, goal_fn=goal_fn, keys=keys,
                                   reward_scale=float(rl.get("reward_scale", 1.0)), device=self.device,
                                   moved_fraction=float(rl.get("moved_fraction") or 0.0),
                                   her_objects=str(rl.get("her_objects") or "joint"),
                                   reward_objects=rl.get("reward_objects"),
                                   relabel_objects=rl.get("her_relabel_objects"))
        buffer_size = int(per_objects(rl["buffer_size"], self.num_objects, "rl.buffer_size"))
        self.buffer = buffer(max(buffer_size, self.T), seed=self.seed)
        demo_eps = int(rl.get("demo_episodes") or 0)
        # kept apart, so a fixed share of every batch stays demonstration (Nair et al. 2018)
        self.demo_buffer = buffer(demo_eps * self.T, seed=self.seed + 1) if demo_eps > 0 else None
        # rl.normalize_slots: running mean/std of the slot features (ECRL, OpenAI HER), see policies/normalizer.py
        self.normalizer = SlotNormalizer(self.layout.slot_dim).to(self.device) if rl.get("normalize_slots") else None
        self.policy = self.actor if self.normalizer is None else NormalizedActor(self.actor, self.normalizer)
        if self.device.type != "cpu":
            self.policy = DevicePolicy(self.policy, self.device)
        self.explore = ExplorationPolicy(self.policy, action_dim=int(self.env.action_spec_unbatched.shape[-1]),
                                         sigma=float(rl["action_noise"]), epsilon=float(rl["epsilon"]))
        dec = rl.get("decay", {}) or {}
        k = self.num_objects
        epoch = int(dec.get("epoch_episodes", 800))
        self.decay = (float(dec.get("final_fraction", 0.5)),
                      int(dec.get("start_epochs") if dec.get("start_epochs") is not None else 10 * k) * epoch,
                      int(dec.get("end_epochs") if dec.get("end_epochs") is not None else 10 * (k + 1)) * epoch)
        self.state = {"frames": 0, "episodes": 0, "updates": 0, "iteration": 0, "best_success": -1.0,
                      "last_eval": None, "elapsed_s": 0.0, "lr_dropped_at": None}
        drop = rl.get("lr_drop") or {}
        self.lr_drop_at = None if drop.get("at_success") is None else float(drop["at_success"])
        self.lr_drop_to = float(drop.get("lr", 1e-4))
        if self.lr_drop_at is not None and not 0.0 <= self.lr_drop_at <= 1.0:
            raise ValueError(f"rl.lr_drop.at_success={self.lr_drop_at} is a success rate: give one in [0, 1] or null")
        if not self.lr_drop_to > 0.0:
            raise ValueError(f"rl.lr_drop.lr={self.lr_drop_to} must be a positive learning rate")
        self.init_normalizer = str(cfg.get("init_normalizer") or "all")
        if self.init_normalizer not in INIT_NORMALIZER:
            raise ValueError(f"init_normalizer={self.init_normalizer!r}; allowed values are {list(INIT_NORMALIZER)}")
        self.logger = logger

    # -------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),  # the policy alone, for blockrl-eval
            "loss": self.loss.state_dict(), "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(), "state": dict(self.state), "rng": {
                "torch": torch.get_rng_state()},
            "config": self.cfg, "layout": self.layout.to_dict(),
            "normalizer": None if self.normalizer is None else self.normalizer.state_dict(),
            "policy": getattr(self.policy_factory, "name", type(self.policy_factory).__name__),
        }

    def save(self) -> None:
        """Write ``replay-<frames>.pt`` then ``checkpoint.pt`` naming it (both atomic), then drop older replays:
        whatever moment a crash hits, ``checkpoint.pt`` and the replay it names form a consistent pair."""
        from blockrl.utils.io import save_checkpoint

        name = f"replay-{self.state['frames']:012d}.pt"
        replay = {"buffer": self.buffer.state_dict(), "frames": self.state["frames"]}
        if self.demo_buffer is not None:
            replay["demo_buffer"] = self.demo_buffer.state_dict()
        save_checkpoint(self.out / name, replay)
        state = self.state_dict()
        state["replay_file"] = name
        save_checkpoint(self.out / "checkpoint.pt", state)
        for old in self.out.glob("replay-*.pt"):
            if old.name != name:
                old.unlink(missing_ok=True)

    def save_best(self) -> None:
        """``best.pt``: the networks and normaliser at the best evaluation so far (no replay, no optimiser state),
        because TD3 can lose a good policy later in a run. ``blockrl-eval run=OUT/best.pt`` evaluates it and
        ``init_from=OUT/best.pt`` starts a run from it; ``resume`` always continues ``checkpoint.pt``."""
        from blockrl.utils.io import save_checkpoint

        state = self.state_dict()
        for key in ("actor_optim", "critic_optim", "rng"):
            state.pop(key)
        save_checkpoint(self.out / BEST, state)

    def load(self) -> bool:
        from blockrl.utils.io import load_checkpoint

        path = self.out / "checkpoint.pt"
        if not path.exists():
            return False
        ckpt = load_checkpoint(path)
        self._check_networks_fit(ckpt["loss"], f"resume from {path}")
        replay = load_checkpoint(self.out / ckpt["replay_file"])
        self.loss.load_state_dict(ckpt["loss"])
        self.actor_optim.load_state_dict(ckpt["actor_optim"])
        self.critic_optim.load_state_dict(ckpt["critic_optim"])
        self.state.update(ckpt["state"])
        # the optimiser state carries the old rl.lr: a resume with another rl.lr must get the one it asked for
        self._set_lr(self.current_lr())
        self._maybe_drop_lr(float(self.state["best_success"]))  # a run resumed with rl.lr_drop that already got there
        trained_with = ckpt.get("normalizer") is not None
        if trained_with != (self.normalizer is not None):
            raise ValueError(f"{path} was trained with rl.normalize_slots={str(trained_with).lower()}; resume with "
                             "the same setting")
        if self.normalizer is not None:
            self.normalizer.load_state_dict(ckpt["normalizer"])
        self.buffer.load_state_dict(replay["buffer"])
        if self.demo_buffer is not None:
            if "demo_buffer" not in replay:
                raise ValueError(f"{path} was trained without demonstrations; resume with rl.demo_episodes=0")
            self.demo_buffer.load_state_dict(replay["demo_buffer"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        return True

    def _check_networks_fit(self, state: dict, what: str) -> None:
        """Raise unless ``state`` (a checkpoint's loss state) has exactly this run's tensors and shapes.

        Needed because ``TD3Loss.load_state_dict`` neither reports missing or unexpected keys of its parameter
        TensorDicts (strict or not) nor fails on them: a checkpoint of other networks would leave these fresh."""
        mine = self.loss.state_dict()
        bad = [f"{k}: {tuple(v.shape)} there, {tuple(mine[k].shape) if k in mine else 'absent'} here"
               for k, v in state.items() if k not in mine or mine[k].shape != v.shape]
        bad += [f"{k}: absent there" for k in mine if k not in state]
        if bad:
            raise ValueError(f"{what}: its networks do not fit this run's (policy options, sizes or slot width "
                             f"differ); {len(bad)} tensors, e.g. " + "; ".join(bad[:3]))

    def current_lr(self) -> float:
        """``rl.lr``, or ``rl.lr_drop.lr`` once an evaluation has reached ``rl.lr_drop.at_success``."""
        dropped = self.lr_drop_at is not None and self.state.get("lr_dropped_at") is not None
        return self.lr_drop_to if dropped else float(self.rl["lr"])

    def _set_lr(self, lr: float) -> None:
        for optim in (self.actor_optim, self.critic_optim):
            for group in optim.param_groups:
                group["lr"] = lr

    def _maybe_drop_lr(self, success: float) -> None:
        """``rl.lr_drop``: the first evaluation at or above ``at_success`` lowers the learning rate for good.
        Near the top the policy moves between good and less good solutions at 5e-4 (README); a smaller step
        keeps what it found. Once only, and the frame is checkpointed, so a resume keeps the lower rate."""
        if self.lr_drop_at is None or self.state.get("lr_dropped_at") is not None or success < self.lr_drop_at:
            return
        self.state["lr_dropped_at"] = int(self.state["frames"])
        self._set_lr(self.lr_drop_to)
        print(f"[blockrl-train] eval success {success:.3f} >= rl.lr_drop.at_success={self.lr_drop_at}: "
              f"lr {float(self.rl['lr']):g} -> {self.lr_drop_to:g} from frame {self.state['frames']}")

    def warm_start(self, source) -> None:
        """Start from another ``blockrl-train`` run's networks (actor, critics, their targets) and slot
        normaliser, e.g. a 1-object policy for the 2-object task: the attention policies take any number of object
        slots with the same weights. Optimiser state, replay, counters and the exploration schedule start fresh.
        ``init_normalizer``: ``all`` (default) carries every statistic; ``varied`` only those of the features
        that varied in the source, restarting the rest from this run's data (a feature the source only saw
        constant, such as the tag of an object it never saw, sits at the std floor there and normalises to the
        clip); ``none`` none.
        A flat critic starts a ``policy.critic_form=per_object`` one as its per-object term: that term is the
        same network on a one-object scene, which is what a 1-object run's critic was trained on."""
        from pathlib import Path

        from blockrl.utils.io import load_checkpoint

        path = Path(source)
        path = path / "checkpoint.pt" if path.is_dir() else path
        if not path.exists():
            raise FileNotFoundError(f"init_from={source}: no blockrl-train checkpoint at {path}")
        ckpt = load_checkpoint(path)
        if "loss" not in ckpt:
            raise ValueError(f"init_from={source}: {path} is not a blockrl-train checkpoint (it has no 'loss' state)")
        theirs = (ckpt.get("config") or {}).get("policy", {}).get("_target_")
        ours = (self.cfg.get("policy") or {}).get("_target_")
        if theirs and ours and theirs != ours:
            raise ValueError(f"init_from={source} was trained with policy {theirs}; this run uses {ours}")
        state = ckpt["loss"]
        mine = self.loss.state_dict()
        if any(".module.term." in k for k in mine) and not any(".module.term." in k for k in state):
            state = {flat_critic_as_term(k): v for k, v in state.items()}
        self._check_networks_fit(state, f"init_from={source}")
        if (ckpt.get("normalizer") is not None) != (self.normalizer is not None):
            raise ValueError(f"init_from={source} was trained with rl.normalize_slots="
                             f"{str(ckpt.get('normalizer') is not None).lower()}; use the same setting")
        self.loss.load_state_dict(state)  # only once every check passed: a refused start changes nothing
        what = "networks"
        if self.normalizer is not None and self.init_normalizer != "none":
            self.normalizer.load_state_dict(ckpt["normalizer"])
            what += " and normaliser"
            if self.init_normalizer == "varied":
                constant = self.normalizer.constant_features()
                self.normalizer.forget(constant)
                what += f" (the {int(constant.sum())} features constant there restart their statistics)"
        print(f"[blockrl-train] {what} from {path} (trained {ckpt['state']['frames']} frames)")

    # -------------------------------------------------------------- training steps
    def _schedule(self) -> None:
        final, start, end = self.decay
        ep = self.state["episodes"]
        self.explore.sigma = linear_decay(float(self.rl["action_noise"]), ep, start, end, final)
        self.explore.epsilon = linear_decay(float(self.rl["epsilon"]), ep, start, end, final)
        self.explore.random = ep < int(self.rl["warmup_episodes"])

    def add_demonstrations(self, episodes: int) -> None:
        """Collect ``episodes`` :class:`~blockrl.envs.scripted.ScriptedPusher` episodes (noise ``rl.demo_noise``)
        into the demonstration buffer before learning: an option against the push task's exploration problem (few
        random episodes touch an object), off in the paper's setting. ``rl.demo_fraction`` of every batch comes
        from it, and ``rl.bc_weight`` > 0 adds Q-filtered behaviour cloning on those rows. They count as env
        frames and episodes."""
        from blockrl.envs.scripted import ScriptedPusher

        if self.demo_buffer is None:
            raise ValueError("add_demonstrations needs rl.demo_episodes > 0 (it sizes the demonstration buffer)")

        pusher = ScriptedPusher(action_scale=self.action_scale,
                                noise=float(self.rl.get("demo_noise", 0.2)))
        rounds = math.ceil(episodes / self.num_envs)
        success = []
        for i in range(rounds):
            self.env.set_seed(self._iter_seed(0) + 500_009 + 1013 * i)  # apart from the training iterations
            data = self.env.rollout(self.T, pusher, break_when_any_done=False)
            self.demo_buffer.extend(data)
            self.demo_buffer.assembler.reset()
            done = data["next", "done"].squeeze(-1)
            success.append(data["next", "is_success"].squeeze(-1)[done].float())
            self.state["frames"] += data.numel()
            self.state["episodes"] += int(done.sum())
        rate = torch.cat(success).mean().item()
        print(f"[blockrl-train] {self.demo_buffer.num_episodes} demonstration episodes ({self.state['frames']} "
              f"frames, success {rate:.2f}) in the demonstration buffer")

    def sample_batch(self) -> TensorDictBase:
        """A replay batch; with demonstrations, ``rl.demo_fraction`` of it from the demonstration buffer, marked
        by a ``demo`` flag (what the behaviour-cloning term reads)."""
        n = int(self.rl["batch_size"])
        if self.demo_buffer is None or not len(self.demo_buffer):
            return self.buffer.sample(n)
        n_demo = min(n - 1, max(1, round(float(self.rl.get("demo_fraction", 0.125)) * n)))
        own, demo = self.buffer.sample(n - n_demo), self.demo_buffer.sample(n_demo)
        own.set("demo", torch.zeros(n - n_demo, dtype=torch.bool))
        demo.set("demo", torch.ones(n_demo, dtype=torch.bool))
        return torch.cat([own, demo], 0)

    def update(self) -> dict:
        """One TD3 gradient step (critic every step, actor and targets every ``policy_delay``)."""
        batch = self.sample_batch()
        if self.shuffle_tags:  # the buffer's generator, so that resume stays exact
            batch = permute_object_tags(batch, self.layout, SLOT_KEYS, self.buffer.generator)
        if self.normalizer is not None:
            batch = self.normalizer.normalize(batch, SLOT_KEYS)
        loss_q, meta = self.loss.value_loss(batch)
        if not torch.isfinite(loss_q):
            raise FloatingPointError(f"non-finite critic loss ({loss_q.item()}) at update {self.state['updates']}")
        self.critic_optim.zero_grad(set_to_none=True)
        loss_q.backward()
        self.critic_optim.step()
        out = {"loss_qvalue": loss_q.detach(), "q_pred": meta["pred_value"].mean(), "q_target": meta["target_value"].mean(),
               "critic/td_error": (meta["pred_value"] - meta["target_value"]).abs().mean()}
        self.state["updates"] += 1
        if self.state["updates"] % int(self.rl["policy_delay"]) == 0:
            loss_a, meta_a = self.loss.actor_loss(batch)
            if not torch.isfinite(loss_a):
                raise FloatingPointError(f"non-finite actor loss ({loss_a.item()}) at update {self.state['updates']}")
            self.actor_optim.zero_grad(set_to_none=True)
            loss_a.backward()
            self.actor_optim.step()
            if self.target_every == "step":
                self.target_updater.step()
            out["loss_actor"] = loss_a.detach()
            out.update({k: meta_a[k] for k in ("bc_loss", "bc_kept") if k in meta_a})
        return out

    def evaluate(self) -> dict:
        if self.eval_env is None:
            self.eval_env = make_env(self.env_cfg, self.encoder, num_envs=int(self.rl["eval_envs"]),
                                     horizon=self.eval_T, seed=self.seed + 10_000, views=self.views, split="train")
        metrics, _ = evaluate(self.eval_env, self.policy, int(self.rl["eval_episodes"]), self.eval_T, self.radius,
                              seed=self.seed + 10_000, progress=True)
        return metrics

    # -------------------------------------------------------------- the loop
    def run(self, resume: bool = False, progress: bool = True) -> dict:
        from torchrl.collectors import Collector
        from tqdm import tqdm

        from blockrl.utils.io import write_metrics

        if resume and self.load():
            print(f"[blockrl-train] resumed from {self.out}/checkpoint.pt at frame {self.state['frames']}")
            if self.logger is not None:
                self.logger.truncate(int(self.state["frames"]))
        else:
            if self.cfg.get("init_from"):
                self.warm_start(self.cfg["init_from"])
            if int(self.rl.get("demo_episodes") or 0) > 0 and self.state["frames"] == 0:
                self.add_demonstrations(int(self.rl["demo_episodes"]))
        per_iter = self.num_envs * self.T
        remaining = self.frames - self.state["frames"]
        if remaining <= 0:
            return self._finish(write_metrics, status="done")
        iters = math.ceil(remaining / per_iter)
        rng = torch.get_rng_state()  # the collector may probe the policy: keep the RNG stream resume-exact
        collector = Collector(self.env, self.explore, frames_per_batch=per_iter, total_frames=iters * per_iter,
                              reset_at_each_iter=True, auto_register_policy_transforms=False)
        torch.set_rng_state(rng)
        self.env.set_seed(self._iter_seed(self.state["iteration"]))  # after the collector's own first reset
        bar = tqdm(total=self.frames, initial=self.state["frames"], desc="blockrl-train", unit="frame",
                   disable=not progress, dynamic_ncols=True)
        eval_every, ckpt_every = int(self.rl["eval_every"]), int(self.rl["checkpoint_every"])
        t_start = time.time() - float(self.state["elapsed_s"])
        # the configured count, not whatever an earlier env's close left (TorchRL raises it when one closes)
        threads = int(self.cfg.get("threads") or torch.get_num_threads())
        torch.set_num_threads(threads)
        try:
            self._schedule()
            for data in collector:
                # TorchRL's batched envs change torch's thread count when they start or stop; pin it, so that
                # float reductions (and hence a resumed run) do not depend on when an env was (re)built.
                torch.set_num_threads(threads)
                t0 = time.time()
                self.buffer.extend(data)
                if self.normalizer is not None:
                    self.normalizer.update(torch.cat([data["slots"], data["goal_slots"]], -2))
                # reset_at_each_iter: the collector drops in-flight episodes (an env that ended early restarted
                # mid-batch), so must the episode assembler, or the next batch would continue them
                self.buffer.assembler.reset()
                n_frames = data.numel()
                done = data["next", "done"].squeeze(-1)
                finished = int(done.sum())
                success = data["next", "is_success"].squeeze(-1)[done].float()
                self.state["frames"] += n_frames
                self.state["episodes"] += finished
                self.state["iteration"] += 1
                row = {"frames": self.state["frames"], "episodes": self.state["episodes"],
                       "train_success": success.mean().item() if finished else float("nan"),
                       "train_return": data["next", "reward"].mean().item(),
                       "sigma": self.explore.sigma, "epsilon": self.explore.epsilon,
                       "explore/moved_share": moved_share(data)}
                n_updates = 0
                if self.state["episodes"] >= int(self.rl["warmup_episodes"]) and len(self.buffer):
                    n_updates = int(round(float(self.rl["utd_ratio"]) * n_frames))
                    t1 = time.time()
                    logs = [self.update() for _ in range(n_updates)]
                    if self.target_every == "iteration" and n_updates:
                        self.target_updater.step()  # ECRL: one polyak step per training round
                    if logs:
                        row.update({k: torch.stack([l[k] for l in logs if k in l]).mean().item()
                                    for k in logs[-1]})
                        row["updates_per_s"] = n_updates / max(time.time() - t1, 1e-9)
                row["updates"] = self.state["updates"]
                row["lr"] = self.actor_optim.param_groups[0]["lr"]
                if n_updates:
                    row.update(actor_critic_probe(self.loss, data, self.action_scale, self.normalizer))
                    if self.num_objects > 1 and hasattr(self.encoder, "encode_goal"):
                        row.update(done_object_probe(self.loss, data, self.encoder, self.action_scale,
                                                     self.normalizer))
                self._schedule()
                collector.update_policy_weights_()
                f = self.state["frames"]
                if eval_every > 0 and (f // eval_every > (f - n_frames) // eval_every or f >= self.frames):
                    ev = self.evaluate()
                    torch.set_num_threads(threads)
                    self.state["last_eval"] = {"frames": f, **ev}
                    if ev["success_rate"] > self.state["best_success"]:
                        self.state["best_success"] = ev["success_rate"]
                        self.save_best()
                    self._maybe_drop_lr(ev["success_rate"])
                    row.update({f"eval/{k}": v for k, v in ev.items()})
                    bar.set_postfix(success=f"{ev['success_rate']:.2f}")
                self.state["elapsed_s"] = time.time() - t_start
                row["minutes"] = self.state["elapsed_s"] / 60
                row["iter_s"] = time.time() - t0
                if self.logger is not None:
                    self.logger.log(row, step=f)
                self.env.set_seed(self._iter_seed(self.state["iteration"]))
                if (ckpt_every > 0 and f // ckpt_every > (f - n_frames) // ckpt_every) or f >= self.frames:
                    self.save()
                bar.update(n_frames)
                stop = self._should_stop(row)
                if stop:
                    if not (self.out / "checkpoint.pt").exists() or self._checkpoint_frame() != f:
                        self.save()
                    return self._finish(write_metrics, status=stop)
                if f >= self.frames:
                    break
        except FloatingPointError as e:
            msg = (f"stopped: {e}. The last good checkpoint ({self.out / 'checkpoint.pt'}, frame "
                   f"{self._checkpoint_frame()}) was kept; lower rl.lr or check the encoder's slots.")
            print(f"[blockrl-train] {msg}")
            self._finish(write_metrics, status="non-finite loss", error=msg)
            raise FloatingPointError(msg) from e
        finally:
            bar.close()
            collector.shutdown()  # (TorchRL raises torch's thread count when batched envs shut down: undo it)
            if self.eval_env is not None:
                self.eval_env.close()
                self.eval_env = None
            torch.set_num_threads(threads)
        return self._finish(write_metrics, status="done")

    def _should_stop(self, row: dict) -> str | None:
        """``rl.stop_success``: stop once an evaluation reaches it; ``rl.max_minutes``: a wall-clock budget."""
        target = self.rl.get("stop_success")
        if target is not None and row.get("eval/success_rate", -1.0) >= float(target):
            return f"reached eval success {row['eval/success_rate']:.3f} >= {float(target)}"
        limit = self.rl.get("max_minutes")
        if limit is not None and self.state["elapsed_s"] / 60 >= float(limit):
            return f"time limit ({float(limit)} min)"
        return None

    def _iter_seed(self, iteration: int) -> int:
        return self.seed * 1_000_003 + 1009 * int(iteration)

    def _checkpoint_frame(self):
        p = self.out / "checkpoint.pt"
        if not p.exists():
            return None
        from blockrl.utils.io import load_checkpoint

        return load_checkpoint(p)["state"]["frames"]

    def _finish(self, write_metrics, status: str, error: str | None = None) -> dict:
        from blockrl.utils.machine import machine_info

        m = {"status": status, "frames": self.state["frames"], "episodes": self.state["episodes"],
             "updates": self.state["updates"], "minutes": self.state["elapsed_s"] / 60,
             "best_eval_success": self.state["best_success"], "final_eval": self.state["last_eval"],
             "num_objects": self.num_objects, "horizon": self.T, "policy": getattr(self.policy_factory, "name", "?"),
             "encoder": encoder_kind(self.encoder), "machine": machine_info()}  # "minutes" depend on it
        if error:
            m["error"] = error
        write_metrics(self.out, m)
        return m


# ---------------------------------------------------------------------------------------------- entry point
def _main(cfg) -> dict:
    from blockrl.utils.io import prepare_out
    from blockrl.utils.logging import RunLogger

    out = prepare_out(cfg.out)
    config = to_container(cfg)
    torch.set_num_threads(int(config.get("threads") or torch.get_num_threads()))
    logger = RunLogger(out, "train", config=config, use_wandb=bool(config.get("wandb", True)),
                       resume=bool(config.get("resume", False)))
    try:
        trainer = Trainer(config, out, logger=logger)
        metrics = trainer.run(resume=bool(config.get("resume", False)), progress=bool(config.get("progress", True)))
        try:
            from blockrl.viz.curves import plot_curves

            cols = ["train_success", "eval/success_rate", "loss_qvalue", "loss_actor"]
            plot_curves(out / "train.csv", out / "learning_curve.png", y=cols, x="frames")
        except Exception as e:  # noqa: BLE001 - a missing plot must not fail a finished run
            print(f"[blockrl-train] learning curve not drawn ({type(e).__name__}: {e})")
    finally:
        logger.close()
    return metrics


def main() -> Any:
    import hydra

    return hydra.main(config_path="../conf", config_name="train", version_base="1.3")(_main)()


if __name__ == "__main__":
    main()

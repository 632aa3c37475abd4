"""One RL run's parts, built by the ``make_*`` factories in the order that fixes the seeded random stream."""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from blockrl.encoders.transform import encoder_kind
from blockrl.rl.envs import env_horizon, env_success_radius, make_env, per_objects
from blockrl.rl.exploration import DevicePolicy, ExplorationPolicy, ExplorationSchedule
from blockrl.rl.loss import ForeachSoftUpdate, compile_networks, make_adam, make_loss
from blockrl.rl.replay import BatchSampler, make_replay
from blockrl.rl.schedule import LrDrop
from blockrl.rl.updater import TD3Updater
from blockrl.utils.errors import ConfigError
from blockrl.utils.io import resolve_device


def fresh_state() -> dict:
    """The counters a checkpoint carries."""
    return {"frames": 0, "episodes": 0, "updates": 0, "iteration": 0, "best_success": -1.0, "last_eval": None,
            "elapsed_s": 0.0, "lr_dropped_at": None}


@dataclass
class Task:
    """What the run trains on: the env config, object count, horizons, success radius, frames."""

    env_cfg: dict
    num_objects: int
    horizon: int
    eval_horizon: int
    radius: float
    action_scale: float
    frames: int
    views: Any = None

    @classmethod
    def from_config(cls, cfg: dict) -> "Task":
        rl, env_cfg = cfg["rl"], dict(cfg["env"])
        k = int(env_cfg.get("num_objects", 1))
        horizon = env_horizon(env_cfg)
        return cls(env_cfg=env_cfg, num_objects=k, horizon=horizon, eval_horizon=int(rl["eval_horizon"] or horizon),
                   radius=env_success_radius(env_cfg), action_scale=float(env_cfg.get("action_scale", 0.125)),
                   frames=int(per_objects(cfg["frames"], k, "frames")), views=rl["views"])


@dataclass
class RLRun:
    """Everything one ``blockrl-train`` run holds; the loop in :mod:`blockrl.cli.train` drives it."""

    cfg: dict
    out: Path
    seed: int
    device: torch.device
    task: Task
    encoder: Any
    env: Any
    policy_factory: Any
    actor: Any
    loss: Any
    updater: TD3Updater
    buffer: Any
    demo_buffer: Any
    sampler: BatchSampler
    normalizer: Any
    policy: Any
    explore: ExplorationPolicy
    schedule: ExplorationSchedule
    lr_drop: LrDrop
    state: dict = field(default_factory=fresh_state)

    @property
    def layout(self):
        return self.encoder.layout

    @property
    def rl(self) -> dict:
        return self.cfg["rl"]

    @property
    def num_envs(self) -> int:
        return int(self.rl["num_envs"])

    def iteration_seed(self, iteration: int) -> int:
        """The envs' seed at the start of collection ``iteration`` (what makes resume exact)."""
        return self.seed * 1_000_003 + 1009 * int(iteration)


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def check_views(env_cfg: dict, encoder) -> None:
    """An image encoder sees in RL the image size and the kind of views it was pretrained on, or the run is
    refused (one line): slots of views at another resolution, or from cameras it never saw, are not the slots the
    encoder learned to make. (Unseen views are an evaluation setting: ``blockrl-eval`` renders them on purpose.)"""
    trained = getattr(encoder, "trained_views", None) or {}
    size = trained.get("image_size")
    if size is None or encoder_kind(encoder) != "image":
        return
    env_size = env_cfg.get("image_size")
    if [int(env_size), int(env_size)] != [int(v) for v in size]:
        raise ConfigError(f"env.image_size={env_size}, but the encoder was pretrained on {size[0]}x{size[1]} views: "
                          f"pass env.image_size={size[0]} (or the scale its dataset was made at)")
    if trained.get("cameras"):
        from blockrl.envs.cameras import HemisphereSampler, views_outside
        from blockrl.envs.env import parse_cameras

        names, num_random = parse_cameras(env_cfg.get("cameras", ("front", "left", "right")))
        sampler = HemisphereSampler.from_config(env_cfg.get("camera_sampler")) if num_random else None
        outside = views_outside(names, sampler, trained["cameras"], trained.get("camera_set", "random"))
        if outside:
            c = trained["cameras"]
            seen = (f"the fixed views {list(c['fixed_views'])}" if trained.get("camera_set") == "fixed" else
                    f"hemisphere views (azimuth {list(c['azimuth'])}, elevation {list(c['elevation'])}, radius "
                    f"{list(c['radius'])} around {list(c['camera_target'])}, fovy {c['fovy']:g})")
            raise ConfigError(f"env.cameras: the encoder was pretrained on {seen}, and these cameras lie outside: "
                              f"{'; '.join(outside)}. Pass env.cameras inside them (unseen views: blockrl-eval)")


def make_encoder(enc_cfg: dict, device: torch.device):
    """The frozen encoder from its config (``encoder.checkpoint=PATH`` loads a pretrained one), on ``device``."""
    from blockrl.encoders import build_encoder

    encoder = build_encoder(enc_cfg)
    if isinstance(encoder, torch.nn.Module):
        encoder.to(device)
    return encoder


def make_actor_critic(policy_factory, layout, env):
    """The actor and one critic (TD3Loss makes the twins); lazy modules are materialised on a fake env step."""
    actor = policy_factory.make_actor(layout)
    critic = policy_factory.make_critic(layout)
    td0 = env.fake_tensordict()[0]
    actor(td0.select(*actor.in_keys).unsqueeze(0))
    return actor, critic


def make_learner(rl: dict, policy_factory, actor, critic, env, device) -> tuple:
    """``(loss, target updater, actor optimiser, critic optimiser)``: TD3 + HER loss, soft update, two Adams."""
    loss = make_loss(actor, critic, env.action_spec_unbatched, rl, policy_factory.deactivate_vmap)
    loss.to(device)
    target_updater = ForeachSoftUpdate(loss, tau=float(rl["tau"]))
    actor_optim = make_adam(loss.actor_network_params, float(rl["lr"]), rl["fused_adam"])
    critic_optim = make_adam(loss.qvalue_network_params, float(rl["lr"]), rl["fused_adam"])
    if rl["compile"]:
        compile_networks(loss)
    return loss, target_updater, actor_optim, critic_optim


def make_policy(actor, normalizer, device):
    """The acting policy: the actor, behind the slot normaliser when there is one, on the envs' CPU tensors."""
    from blockrl.policies.normalizer import NormalizedActor

    policy = actor if normalizer is None else NormalizedActor(actor, normalizer)
    return policy if device.type == "cpu" else DevicePolicy(policy, device)


def make_exploration(rl: dict, policy, env, num_objects: int) -> tuple[ExplorationPolicy, ExplorationSchedule]:
    explore = ExplorationPolicy(policy, action_dim=int(env.action_spec_unbatched.shape[-1]),
                                sigma=float(rl["action_noise"]), epsilon=float(rl["epsilon"]))
    schedule = ExplorationSchedule(rl["action_noise"], rl["epsilon"], rl["warmup_episodes"], rl["decay"], num_objects)
    return explore, schedule


def make_run(cfg: dict, out, encoder=None, policy_factory=None) -> RLRun:
    """Build every part of a run from its config (``conf/train.yaml`` composed); ``encoder`` / ``policy_factory``
    replace the configured ones (tests, benchmarks)."""
    from blockrl.policies import get_policy
    from blockrl.policies.normalizer import SlotNormalizer
    from blockrl.replay.augment import check_shuffle_tags

    rl, seed = cfg["rl"], int(cfg["seed"])
    seed_everything(seed)
    device = resolve_device(cfg["device"] or "cpu")  # envs step on the CPU; encoder, replay and updates here
    encoder = encoder if encoder is not None else make_encoder(cfg["encoder"], device)
    if rl["shuffle_tags"]:
        check_shuffle_tags(encoder)
    task = Task.from_config(cfg)
    check_views(task.env_cfg, encoder)
    env = make_env(task.env_cfg, encoder, num_envs=int(rl["num_envs"]), horizon=task.horizon, seed=seed,
                   parallel=bool(rl["parallel"]), views=task.views, split="train")
    policy_factory = policy_factory if policy_factory is not None else get_policy(cfg["policy"])
    actor, critic = make_actor_critic(policy_factory, encoder.layout, env)
    loss, target_updater, actor_optim, critic_optim = make_learner(rl, policy_factory, actor, critic, env, device)
    buffer, demo_buffer = make_replay(rl, encoder, num_objects=task.num_objects, horizon=task.horizon,
                                      radius=task.radius, seed=seed, device=device)
    normalizer = SlotNormalizer(encoder.layout.slot_dim).to(device) if rl["normalize_slots"] else None
    policy = make_policy(actor, normalizer, device)
    explore, schedule = make_exploration(rl, policy, env, task.num_objects)
    sampler = BatchSampler(buffer, rl["batch_size"], demo_buffer, rl["demo_fraction"], encoder.layout,
                           rl["shuffle_tags"], normalizer)
    state = fresh_state()
    updater = TD3Updater(loss, sampler, actor_optim, critic_optim, target_updater, state,
                         policy_delay=int(rl["policy_delay"]), target_update=str(rl["target_update"]))
    return RLRun(cfg=cfg, out=Path(out), seed=seed, device=device, task=task, encoder=encoder, env=env,
                 policy_factory=policy_factory, actor=actor, loss=loss, updater=updater, buffer=buffer,
                 demo_buffer=demo_buffer, sampler=sampler, normalizer=normalizer, policy=policy, explore=explore,
                 schedule=schedule, lr_drop=LrDrop.from_config(rl), state=state)

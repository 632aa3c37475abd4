"""Replay for blockrl-train: the HER buffer (and an optional demonstration buffer) and the batch pipeline that feeds
the TD3 update (mix in demonstrations, permute object tags, normalise slots).

The batch steps are not TorchRL ``ReplayBuffer`` transforms because a batch draws from two buffers and the
normaliser's statistics move with every collected round, after the buffer has stored it."""
from __future__ import annotations

import functools

import torch
from tensordict import TensorDictBase

from blockrl.encoders.transform import encoder_kind
from blockrl.replay.augment import permute_object_tags
from blockrl.replay.her import DEFAULT_KEYS, HERReplayBuffer
from blockrl.rl.envs import per_objects
from blockrl.utils.errors import ConfigError

SLOT_KEYS = ("slots", "goal_slots", ("next", "slots"), ("next", "goal_slots"))


def her_goals(rl: dict, encoder) -> tuple[str, list, object]:
    """``(goal source, stored keys, goal function)``: HER rebuilds goal slots from the encoder where it can
    (``encoder=state``), else takes the future step's slots."""
    keys = list(DEFAULT_KEYS)
    source = rl["her_goal_source"] or ("encoder" if encoder_kind(encoder) == "state" else "future_slots")
    if source != "encoder":
        return source, keys, None

    def goal_fn(s):
        return encoder.encode_goal(s["desired_goal"], s["object_factors"], s["object_pos"])

    return source, keys + ["object_pos", "object_factors"], goal_fn


def make_replay(rl: dict, encoder, *, num_objects: int, horizon: int, radius: float, seed: int, device):
    """``(buffer, demo_buffer or None)``: the HER buffer of ``rl.buffer_size`` transitions and, with
    ``rl.demo_episodes`` > 0, a separate buffer for demonstrations (so that a fixed share of every batch stays
    demonstration, Nair et al. 2018)."""
    for key in ("reward_objects", "her_relabel_objects"):  # fail at start-up, not at the first sample
        if (rl[key] or 0) > num_objects:
            raise ConfigError(f"rl.{key}={rl[key]} but env.num_objects={num_objects}")
    source, keys, goal_fn = her_goals(rl, encoder)
    buffer = functools.partial(HERReplayBuffer, max_episode_steps=horizon, her_ratio=float(rl["her_ratio"]),
                               success_radius=radius, goal_source=source, goal_fn=goal_fn, keys=keys,
                               reward_scale=float(rl["reward_scale"]), device=device,
                               moved_fraction=float(rl["moved_fraction"] or 0.0),
                               her_objects=str(rl["her_objects"] or "joint"),
                               reward_objects=rl["reward_objects"], relabel_objects=rl["her_relabel_objects"],
                               n_step=int(rl["n_step"]), gamma=float(rl["gamma"]))
    size = int(per_objects(rl["buffer_size"], num_objects, "rl.buffer_size"))
    main = buffer(max(size, horizon), seed=seed)
    demo_episodes = int(rl["demo_episodes"] or 0)
    return main, (buffer(demo_episodes * horizon, seed=seed + 1) if demo_episodes > 0 else None)


class BatchSampler:
    """Draws the replay batches of the TD3 update: ``batch_size`` rows, ``demo_fraction`` of them from the
    demonstration buffer (flagged ``demo``), then the optional batch transforms: ``shuffle_tags`` permutes the
    objects' index tags (with the buffer's generator, so that resume stays exact) and the slot normaliser."""

    def __init__(self, buffer, batch_size: int, demo_buffer=None, demo_fraction: float = 0.125, layout=None,
                 shuffle_tags: bool = False, normalizer=None) -> None:
        self.buffer, self.demo_buffer = buffer, demo_buffer
        self.batch_size, self.demo_fraction = int(batch_size), float(demo_fraction)
        self.layout, self.shuffle_tags, self.normalizer = layout, bool(shuffle_tags), normalizer

    def raw(self) -> TensorDictBase:
        """A batch as stored (demonstrations mixed in), before the batch transforms."""
        n = self.batch_size
        if self.demo_buffer is None or not len(self.demo_buffer):
            return self.buffer.sample(n)
        n_demo = min(n - 1, max(1, round(self.demo_fraction * n)))
        own, demo = self.buffer.sample(n - n_demo), self.demo_buffer.sample(n_demo)
        own.set("demo", torch.zeros(n - n_demo, dtype=torch.bool))
        demo.set("demo", torch.ones(n_demo, dtype=torch.bool))
        return torch.cat([own, demo], 0)

    def sample(self) -> TensorDictBase:
        batch = self.raw()
        if self.shuffle_tags:
            batch = permute_object_tags(batch, self.layout, SLOT_KEYS, self.buffer.generator)
        if self.normalizer is not None:
            batch = self.normalizer.normalize(batch, SLOT_KEYS)
        return batch

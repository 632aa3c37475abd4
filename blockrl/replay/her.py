"""Hindsight experience replay (``future`` strategy) over latent-only episode storage.

Why not ``torchrl.data.HERReplayBuffer``: in TorchRL 0.14.1 it raises once its storage wraps around, its
default ``future`` goals come one step early (its default ``achieved_goal_key`` is the state before the step),
and it finds episode boundaries from done flags only, so a flattened ``[n_envs, T]`` batch of unfinished
episodes leaks goals across envs. This buffer is built on a TorchRL ``LazyTensorStorage`` (public API only:
``set``, indexing, ``len``) whose items are whole episodes ``[T]``:

- :class:`EpisodeAssembler` cuts collector batches ``[n_envs, steps]`` into episodes per env (using
  ``("next", "done")``), so an episode never mixes envs, and partial episodes wait for their end.
- :class:`HERReplayBuffer` stores finished episodes round-robin (the oldest is overwritten), samples transitions
  uniformly, and relabels a ``her_ratio`` fraction with a goal achieved at a uniformly drawn step ``t' >= t`` of
  the same episode: the new desired goal is ``("next", "achieved_goal")[t']`` (the positions reached after
  step ``t'``, so a relabelled transition at ``t' = t`` is a success) and the reward and success are recomputed
  from the stored ground-truth positions by :mod:`blockrl.envs.task` (paper Eq. 11/12), as the env computes them.

Checkpoints (:meth:`HERReplayBuffer.state_dict`) hold the filled episodes only, copied out of the preallocated
storage, so a replay file grows with what was collected, not with ``capacity``.

Latent goals. The policy reads ``goal_slots``, so relabelling must also change them. ``goal_source="future_slots"``
(the default, and what ECRL does for image latents) uses the encoding of the achieved state itself,
``("next", "slots")[t']``: for an image encoder the goal slots of a real goal are the encoding of the goal
scene's images, and the future state's images are exactly such a scene. ``goal_source="encoder"`` calls
``goal_fn(sample)`` instead, which must return goal slots computed from ``sample["desired_goal"]`` (what the
oracle state encoder does: goal slots are a function of positions and factors).
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage

from blockrl.envs.task import SUCCESS_RADIUS, is_success, moved_objects, push_reward

GOAL_SOURCES = ("future_slots", "encoder")
HER_OBJECTS = ("joint", "independent")

#: keys kept per step (everything else, images above all, is dropped before storage)
DEFAULT_KEYS: tuple = (
    "slots", "goal_slots", "achieved_goal", "desired_goal", "action",
    ("next", "slots"), ("next", "achieved_goal"), ("next", "reward"), ("next", "is_success"),
    ("next", "done"), ("next", "terminated"), ("next", "truncated"),
)


class EpisodeAssembler:
    """Cuts ``[n_envs, steps]`` collector batches into finished episodes, one env at a time.

    Unfinished tails are kept per env and continued by the next batch, so episodes that span collector batches
    stay whole, and nothing from env ``i`` ever lands in an episode of env ``j``.
    """

    def __init__(self, keys: Sequence = DEFAULT_KEYS) -> None:
        self.keys = list(keys)
        self._pending: dict[int, list[TensorDictBase]] = {}

    def reset(self) -> None:
        self._pending.clear()

    def state_dict(self) -> dict:
        """The unfinished episode tail of each env, ``{str(env): tail.to_dict()}``."""
        return {str(k): torch.cat(v, 0).to_dict() for k, v in self._pending.items()}

    def load_state_dict(self, state: dict) -> None:
        self._pending = {int(k): [TensorDict.from_dict(v, batch_dims=1)] for k, v in state.items()}

    def __call__(self, batch: TensorDictBase) -> list[TensorDictBase]:
        if batch.ndim == 1:
            batch = batch.unsqueeze(0)
        if batch.ndim != 2:
            raise ValueError(f"expected a [n_envs, steps] or [steps] batch, got batch_size {tuple(batch.batch_size)}")
        missing = [k for k in self.keys if k not in batch.keys(include_nested=True)]
        if missing:
            raise KeyError(f"collector batch lacks {missing} (has {sorted(map(str, batch.keys(True, True)))})")
        batch = batch.select(*self.keys)
        done = batch.get(("next", "done")).reshape(batch.shape)
        episodes = []
        for env in range(batch.shape[0]):
            ends = torch.nonzero(done[env]).flatten().tolist()
            start = 0
            for end in ends:
                parts = self._pending.pop(env, []) + [batch[env, start:end + 1]]
                episodes.append(torch.cat(parts, 0))
                start = end + 1
            if start < batch.shape[1]:
                self._pending.setdefault(env, []).append(batch[env, start:].clone())
        return episodes


class HERReplayBuffer:
    """Round-robin storage of whole episodes with ``future``-strategy hindsight relabelling.

    Args:
        capacity: maximum number of stored transitions (``capacity // max_episode_steps`` episodes).
        max_episode_steps: horizon T; episodes are padded to it.
        her_ratio: fraction of each sampled batch whose goal is relabelled (paper Table 6: 0.3).
        success_radius: R of Eq. 12 (metres), for the relabelled ``is_success``.
        goal_source: ``"future_slots"`` or ``"encoder"`` (then ``goal_fn`` is required), see the module doc.
        reward_scale: the recomputed reward (Eq. 11, metres) is multiplied by this for training (ECRL trains on
            ``2 * r / 0.39``: distances over the table's half-diagonal, times 2; evaluation reports Eq. 11 itself).
        moved_fraction: share of each batch drawn from episodes in which some object moved more than
            ``moved_threshold`` metres (xy, from its start), when there are any; the rest is drawn uniformly. Push
            rewards only change on contact, and few exploratory episodes touch an object, so uniform batches hold
            almost no transition from which a critic can learn what pushing does (in the spirit of Zhao and
            Tresp's 2018 energy-based prioritisation for HER). 0 (the default) is uniform sampling.
        her_objects: ``"joint"`` (ECRL, the paper): a relabelled row takes every object's goal from one future step.
            ``"independent"``: each object's goal is relabelled on its own, with probability ``her_ratio`` and from
            its own future step, and otherwise keeps the episode's goal. With several objects that yields goals in
            which some objects already sit at their (hindsight) goal while others still have the real one, the
            "push this one, leave that one" sub-tasks a multi-object policy has to learn, which joint relabelling
            produces only when the agent happened to leave an object alone. Needs ``goal_source="encoder"``: goal
            slots must follow per-object positions, and image slots are not tied to objects.
        reward_objects: the training reward averages the distances of the first N objects only (None: all, as
            Eq. 11). Not in the paper; with ``FrankaPushEnv(moving_objects=N, moving_order="first")`` it leaves the
            distractors out of the reward, a probe of what they cost there. Success still counts every object.
        relabel_objects: hindsight goals for the first N objects only; the others keep the episode's goal (None:
            every object). Not in the paper: with ``FrankaPushEnv(moving_objects=N, moving_order="first")`` the
            distractors then keep their real goal (where they started) in relabelled rows too, where joint
            relabelling would ask, after a bump, to push a distractor to where it was bumped. A probe of what those
            hindsight rows cost. Needs ``goal_source="encoder"``, as ``her_objects="independent"`` does.
        n_step: n-step returns (not in the paper, which uses 1): a sampled transition from step t sums the
            (relabelled) rewards of steps t..t+n-1, discounted by ``gamma``, and its ``next`` state is that of step
            t+n-1 (the episode's last step where the episode ends sooner); ``steps_to_next_obs`` holds the number of
            steps, from which TorchRL's TD(0) estimator discounts the bootstrap by ``gamma ** steps``. The goal of a
            row is fixed before the window is read, so hindsight goals stay consistent along it.
        gamma: the discount of the rewards inside an n-step window (the loss's gamma).
        seed: seeds the sampling generator (saved and restored with :meth:`state_dict`).
    """

    def __init__(self, capacity: int, max_episode_steps: int, her_ratio: float = 0.3,
                 success_radius: float = SUCCESS_RADIUS,
                 goal_source: str = "future_slots", goal_fn: Callable[[TensorDictBase], torch.Tensor] | None = None,
                 keys: Sequence = DEFAULT_KEYS, seed: int = 0, device: str | torch.device = "cpu",
                 reward_scale: float = 1.0, moved_fraction: float = 0.0, moved_threshold: float = 0.02,
                 her_objects: str = "joint", reward_objects: int | None = None,
                 relabel_objects: int | None = None, n_step: int = 1, gamma: float = 0.98) -> None:
        if not 0.0 <= her_ratio <= 1.0:
            raise ValueError(f"her_ratio must be in [0, 1], got {her_ratio}")
        if not 0.0 <= moved_fraction < 1.0:
            raise ValueError(f"moved_fraction must be in [0, 1), got {moved_fraction}")
        if goal_source not in GOAL_SOURCES:
            raise ValueError(f"goal_source must be one of {GOAL_SOURCES}, got {goal_source!r}")
        if goal_source == "encoder" and goal_fn is None:
            raise ValueError("goal_source='encoder' needs goal_fn(sample) -> goal_slots")
        if her_objects not in HER_OBJECTS:
            raise ValueError(f"her_objects must be one of {HER_OBJECTS}, got {her_objects!r}")
        if her_objects == "independent" and goal_source != "encoder":
            raise ValueError("her_objects='independent' needs goal_source='encoder' (goal slots computed from "
                             "per-object positions, as encoder=state does); the future step's slots of an image "
                             "encoder cannot be split by object")
        if reward_objects is not None and int(reward_objects) < 1:
            raise ValueError(f"reward_objects must be >= 1 (or None for all objects), got {reward_objects}")
        self.reward_objects = None if reward_objects is None else int(reward_objects)
        if relabel_objects is not None and int(relabel_objects) < 1:
            raise ValueError(f"relabel_objects must be >= 1 (or None for all objects), got {relabel_objects}")
        if relabel_objects is not None and goal_source != "encoder":
            raise ValueError("relabel_objects needs goal_source='encoder' (goal slots computed from per-object "
                             "positions, as encoder=state does); an image encoder's future slots cannot be split")
        self.relabel_objects = None if relabel_objects is None else int(relabel_objects)
        if int(n_step) < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        self.n_step, self.gamma = int(n_step), float(gamma)
        if max_episode_steps < 1 or capacity < max_episode_steps:
            raise ValueError(f"capacity ({capacity}) must hold at least one episode of {max_episode_steps} steps")
        self.T = int(max_episode_steps)
        self.max_episodes = int(capacity) // self.T
        self.her_ratio = float(her_ratio)
        self.success_radius = float(success_radius)
        self.reward_scale = float(reward_scale)
        self.goal_source = goal_source
        self.goal_fn = goal_fn
        self.her_objects = her_objects
        self.assembler = EpisodeAssembler(keys)
        self.storage = LazyTensorStorage(self.max_episodes, device=device)
        self.lengths = torch.zeros(self.max_episodes, dtype=torch.long)
        self.moved_fraction, self.moved_threshold = float(moved_fraction), float(moved_threshold)
        self.moved = torch.zeros(self.max_episodes, dtype=torch.bool)  # some object moved > moved_threshold
        self.cursor = 0
        self.num_episodes = 0
        self.generator = torch.Generator().manual_seed(seed)

    def bytes_per_transition(self) -> int | None:
        """Bytes the storage holds per env step (slots, goals, action, reward, flags; no images), or None while
        empty: what a replay of ``N`` transitions costs in memory, about ``N`` times this."""
        if self.num_episodes == 0:
            return None
        row = self.storage[:1]
        return int(sum(t.element_size() * t.numel() for t in row.values(True, True)) // self.T)

    # ---------------------------------------------------------------- writing
    def __len__(self) -> int:
        """Stored transitions."""
        return int(self.lengths.sum())

    def extend(self, batch: TensorDictBase) -> int:
        """Add a collector batch ``[n_envs, steps]``; returns the number of episodes it finished."""
        episodes = self.assembler(batch)
        for ep in episodes:
            self.add_episode(ep)
        return len(episodes)

    def add_episode(self, episode: TensorDictBase) -> None:
        n = episode.shape[0]
        if n > self.T:
            raise ValueError(f"episode of {n} steps exceeds max_episode_steps={self.T}")
        if n < self.T:  # pad by repeating the last step; padded steps are never sampled
            pad = episode[-1:].expand(self.T - n).clone()
            episode = torch.cat([episode, pad], 0)
        self.storage.set(self.cursor, episode)  # sequential writes: the storage's length stays right
        self.lengths[self.cursor] = n
        self.moved[self.cursor] = self._moved(episode[:n])
        self.cursor = (self.cursor + 1) % self.max_episodes
        self.num_episodes += 1

    def _moved(self, episode: TensorDictBase) -> torch.Tensor:
        """:func:`moved_objects` of ``episode [L]`` (or of each episode of ``[E, L]``), on the CPU."""
        return moved_objects(episode.get("achieved_goal"), episode.get(("next", "achieved_goal")),
                             self.moved_threshold).cpu()

    # ---------------------------------------------------------------- sampling
    def _stored(self, keys) -> TensorDictBase:
        """The stored episodes' ``keys`` alone: ``storage[:]`` is a view of the filled rows, so indexing the
        selection gathers only those entries."""
        return self.storage[:].select(*keys)

    def _sample_episodes(self, batch_size: int, g: torch.Generator) -> torch.Tensor:
        """Storage rows of ``batch_size`` transitions, uniform over transitions, except that ``moved_fraction`` of
        them come from episodes that moved an object (when any is stored)."""
        weights = self.lengths.float()
        n_moved = round(self.moved_fraction * batch_size)
        moved = weights * self.moved
        if n_moved == 0 or not bool(moved.any()):
            return torch.multinomial(weights, batch_size, replacement=True, generator=g)
        return torch.cat([torch.multinomial(moved, n_moved, replacement=True, generator=g),
                          torch.multinomial(weights, batch_size - n_moved, replacement=True, generator=g)])

    def sample(self, batch_size: int) -> TensorDictBase:
        """A batch of transitions ready for ``TD3Loss`` (``next.goal_slots`` equals ``goal_slots``).

        Extra keys: ``episode`` (storage row), ``step`` (t), ``her`` (bool: some object's goal relabelled),
        ``object_goal_step`` (``[B, K]``: the step t' each object's goal comes from, t where it kept the episode's
        goal) and ``goal_step`` (its maximum over objects).
        """
        if len(self) == 0:
            raise RuntimeError("the replay buffer holds no finished episode yet")
        g = self.generator
        ep = self._sample_episodes(batch_size, g)
        lengths = self.lengths[ep]
        t = (torch.rand(batch_size, generator=g) * lengths).long().clamp_max(lengths - 1)
        sample = self.storage[ep, t].clone()
        desired = sample.get("desired_goal")
        k = desired.shape[-2]
        if self.her_objects == "joint":
            relabel = (torch.rand(batch_size, generator=g) < self.her_ratio)[:, None].expand(batch_size, k)
            u = torch.rand(batch_size, generator=g)[:, None].expand(batch_size, k)
        else:
            relabel = torch.rand(batch_size, k, generator=g) < self.her_ratio
            u = torch.rand(batch_size, k, generator=g)
        if self.relabel_objects is not None:
            if self.relabel_objects > k:
                raise ValueError(f"relabel_objects={self.relabel_objects} but the stored episodes have {k} objects")
            relabel = relabel.clone()
            relabel[:, self.relabel_objects:] = False  # the rest keep the episode's goal
        # future strategy: t' uniform in [t, L-1], per object
        future = t[:, None] + (u * (lengths - t)[:, None]).long().clamp_max((lengths - 1 - t)[:, None])
        goal_t = torch.where(relabel, future, t[:, None])  # [B, K]
        her = relabel.any(-1)

        if her.any():
            rows = her.nonzero().squeeze(-1)
            if self.her_objects == "joint":
                future_keys = [("next", "achieved_goal")] + [("next", "slots")] * (self.goal_source == "future_slots")
                fut = self._stored(future_keys)[ep[rows], goal_t[rows, 0]]
                ach = fut.get(("next", "achieved_goal")).to(desired.dtype)
                desired[rows] = torch.where(relabel[rows, :, None], ach, desired[rows])
                if self.goal_source == "future_slots":
                    goal_slots = sample.get("goal_slots")
                    goal_slots[rows] = fut.get(("next", "slots")).to(goal_slots.dtype)
                    sample.set("goal_slots", goal_slots)
            else:  # object i's goal from its own step: entry [r, i, i] of the [R, K, K, 2] gather
                ach = self._stored([("next", "achieved_goal")])[ep[rows, None].expand(-1, k), goal_t[rows]]
                ach = ach.get(("next", "achieved_goal")).diagonal(dim1=1, dim2=2).transpose(1, 2)
                desired[rows] = torch.where(relabel[rows, :, None], ach.to(desired.dtype), desired[rows])
            sample.set("desired_goal", desired)
            if self.goal_source == "encoder":
                goal_slots = sample.get("goal_slots")
                goal_slots[rows] = self.goal_fn(sample[rows]).to(goal_slots.dtype)
                sample.set("goal_slots", goal_slots)
        n = self.reward_objects or k
        if n > k:
            raise ValueError(f"reward_objects={n} but the stored episodes have {k} objects")
        if self.n_step > 1:
            reward = self._n_step_window(sample, ep, t, lengths, desired, n)
        else:
            achieved = sample.get(("next", "achieved_goal"))
            reward = push_reward(achieved[..., :n, :], desired[..., :n, :]) * self.reward_scale
        achieved = sample.get(("next", "achieved_goal"))
        sample.set(("next", "reward"), reward.to(sample.get(("next", "reward")).dtype).reshape(
            sample.get(("next", "reward")).shape))
        succ = sample.get(("next", "is_success"))
        sample.set(("next", "is_success"), is_success(achieved, desired, self.success_radius).reshape(succ.shape)
                   .to(succ.dtype))
        sample.set(("next", "desired_goal"), desired.clone())
        sample.set(("next", "goal_slots"), sample.get("goal_slots").clone())
        sample.set("episode", ep)
        sample.set("step", t)
        sample.set("her", her)
        sample.set("object_goal_step", goal_t)
        sample.set("goal_step", goal_t.max(-1).values)
        return sample

    def _n_step_window(self, sample: TensorDictBase, ep: torch.Tensor, t: torch.Tensor, lengths: torch.Tensor,
                       desired: torch.Tensor, n_reward: int) -> torch.Tensor:
        """The discounted reward of steps t..end (``end = min(t + n_step, L) - 1``) under the row's goal; moves the
        sample's ``next`` entries to step ``end`` and sets ``steps_to_next_obs``."""
        n = self.n_step
        end = torch.minimum(t + n, lengths) - 1
        offsets = torch.arange(n)
        idx = (t[:, None] + offsets).minimum(end[:, None])  # [B, n]: the window's steps (the last one repeated)
        ach = self._stored([("next", "achieved_goal")])[ep[:, None].expand(-1, n), idx].get(("next", "achieved_goal"))
        rewards = push_reward(ach[..., :n_reward, :].to(desired.dtype), desired[:, None, :n_reward, :])
        steps = end - t + 1
        weights = torch.where(offsets[None] < steps[:, None], self.gamma ** offsets.to(rewards.dtype), 0.0)
        last = self.storage[ep, end]
        for key in last.get("next").keys(include_nested=True, leaves_only=True):
            key = key if isinstance(key, tuple) else (key,)
            if ("next", *key) != ("next", "reward"):
                sample.set(("next", *key), last.get(("next", *key)))
        sample.set("steps_to_next_obs", steps.reshape(-1, 1))
        return (rewards * weights).sum(-1) * self.reward_scale

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Everything needed to resume exactly: the filled episodes (copies, so that saving does not write the
        whole preallocated storage), their lengths, cursor, pending partial episodes, RNG."""
        n = self.stored_episodes
        data = self.storage[:n].clone().to_dict() if n else {}
        return {"data": data, "lengths": self.lengths[:n].clone(), "max_episodes": self.max_episodes,
                "cursor": self.cursor, "num_episodes": self.num_episodes, "generator": self.generator.get_state(),
                "pending": self.assembler.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        n = min(int(state["num_episodes"]), self.max_episodes)
        # replay files written before they held the filled part only carry every row's length
        saved = int(state.get("max_episodes", len(state["lengths"])))
        if saved != self.max_episodes:
            raise ValueError(f"checkpointed replay holds {saved} episodes, this buffer "
                             f"{self.max_episodes}: resume with the same rl.buffer_size and horizon")
        if n:
            data = TensorDict.from_dict(state["data"], batch_dims=2)
            self.storage.set(torch.arange(n), data)
        self.lengths.zero_()
        self.lengths[:n] = state["lengths"][:n]
        self.moved.zero_()
        if n:  # derived from the stored positions, so checkpoints from before the flag load too
            self.moved[:n] = self._moved(self.storage[:n])
        self.cursor = int(state["cursor"])
        self.num_episodes = int(state["num_episodes"])
        self.generator.set_state(state["generator"])
        self.assembler.load_state_dict(state["pending"])

    @property
    def stored_episodes(self) -> int:
        """Episodes held (at most ``max_episodes``)."""
        return min(self.num_episodes, self.max_episodes)

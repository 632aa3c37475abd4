"""Collection: a TorchRL ``Collector`` of whole episodes per round, and what each round adds to the run."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from blockrl.rl.diagnostics import moved_share


def frames_per_round(run) -> int:
    """Every round collects one episode per env (``reset_at_each_iter``), so frames come in these units."""
    return run.num_envs * run.task.horizon


def make_collector(run):
    """A ``Collector`` running the exploration policy for the frames left, re-seeding the envs per round.

    Whole episodes per round (``reset_at_each_iter``) make resume exact: the envs are re-seeded at the start of
    every round. Warm-up is the exploration policy's uniform branch rather than ``init_random_frames`` (counted in
    episodes, as ECRL does)."""
    from torchrl.collectors import Collector

    per_round = frames_per_round(run)
    rounds = math.ceil((run.task.frames - run.state["frames"]) / per_round)
    rng = torch.get_rng_state()  # the collector may probe the policy: keep the RNG stream resume-exact
    collector = Collector(run.env, run.explore, frames_per_batch=per_round, total_frames=rounds * per_round,
                          reset_at_each_iter=True, auto_register_policy_transforms=False)
    torch.set_rng_state(rng)
    run.env.set_seed(run.iteration_seed(run.state["iteration"]))  # after the collector's own first reset
    return collector


def record_round(run, data: TensorDictBase) -> dict:
    """Store a collected round (replay, normaliser statistics, counters); the start of its ``train.csv`` row."""
    run.buffer.extend(data)
    if run.normalizer is not None:
        run.normalizer.update(torch.cat([data["slots"], data["goal_slots"]], -2))
    # reset_at_each_iter: the collector drops in-flight episodes (an env that ended early restarted mid-batch), so
    # must the episode assembler, or the next batch would continue them
    run.buffer.assembler.reset()
    done = data["next", "done"].squeeze(-1)
    finished = int(done.sum())
    success = data["next", "is_success"].squeeze(-1)[done].float()
    run.state["frames"] += data.numel()
    run.state["episodes"] += finished
    run.state["iteration"] += 1
    return {"frames": run.state["frames"], "episodes": run.state["episodes"],
            "train_success": success.mean().item() if finished else float("nan"),
            "train_return": data["next", "reward"].mean().item(),
            "sigma": run.explore.sigma, "epsilon": run.explore.epsilon, "explore/moved_share": moved_share(data)}


def updates_due(run, n_frames: int) -> int:
    """Gradient steps after a round of ``n_frames``: ``rl.utd_ratio`` per frame once warm-up is over."""
    if run.state["episodes"] < int(run.rl["warmup_episodes"]) or not len(run.buffer):
        return 0
    return int(round(float(run.rl["utd_ratio"]) * n_frames))

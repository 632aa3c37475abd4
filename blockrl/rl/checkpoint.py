"""Checkpoints of an RL run: exact resume (``checkpoint.pt`` + ``replay-<frames>.pt``), ``best.pt``, warm starts.

``checkpoint.pt`` holds networks, targets, optimisers, normaliser, counters and RNG state; the replay it names is a
separate file written first, so whatever moment a crash hits, the pair on disk is consistent."""
from __future__ import annotations

from pathlib import Path

import torch

from blockrl.rl.loss import flat_critic_as_term
from blockrl.utils.errors import CheckpointError, ConfigError, MissingCheckpointError
from blockrl.utils.io import load_checkpoint, save_checkpoint

CHECKPOINT = "checkpoint.pt"
BEST = "best.pt"  # the weights at the best evaluation success
INIT_NORMALIZER = ("all", "varied", "none")  # init_from: which of the source's normaliser statistics to carry


def run_state(run) -> dict:
    """Everything but the replay: the actor alone (for blockrl-eval), the loss (networks and targets), optimisers,
    counters, RNG, config, layout and normaliser."""
    return {
        "actor": run.actor.state_dict(),
        "loss": run.loss.state_dict(), "actor_optim": run.updater.actor_optim.state_dict(),
        "critic_optim": run.updater.critic_optim.state_dict(), "state": dict(run.state),
        "rng": {"torch": torch.get_rng_state()}, "config": run.cfg, "layout": run.layout.to_dict(),
        "normalizer": None if run.normalizer is None else run.normalizer.state_dict(),
        "policy": getattr(run.policy_factory, "name", type(run.policy_factory).__name__),
    }


def save_run(run) -> None:
    """Write ``replay-<frames>.pt`` then ``checkpoint.pt`` naming it (both atomic), then drop older replays."""
    name = f"replay-{run.state['frames']:012d}.pt"
    replay = {"buffer": run.buffer.state_dict(), "frames": run.state["frames"]}
    if run.demo_buffer is not None:
        replay["demo_buffer"] = run.demo_buffer.state_dict()
    save_checkpoint(run.out / name, replay)
    state = run_state(run)
    state["replay_file"] = name
    save_checkpoint(run.out / CHECKPOINT, state)
    for old in run.out.glob("replay-*.pt"):
        if old.name != name:
            old.unlink(missing_ok=True)


def save_best(run) -> None:
    """``best.pt``: the networks and normaliser at the best evaluation so far (no replay, no optimiser state),
    because TD3 can lose a good policy later in a run. ``blockrl-eval run=OUT/best.pt`` evaluates it and
    ``init_from=OUT/best.pt`` starts a run from it; ``resume`` always continues ``checkpoint.pt``."""
    state = run_state(run)
    for key in ("actor_optim", "critic_optim", "rng"):
        state.pop(key)
    save_checkpoint(run.out / BEST, state)


def checkpoint_frame(out: Path):
    """The frame count of ``out/checkpoint.pt`` (None if there is none)."""
    path = Path(out) / CHECKPOINT
    return load_checkpoint(path)["state"]["frames"] if path.exists() else None


def current_loss_keys(state: dict) -> dict:
    """A loss state in today's key names: runs written before the clamped TD(0) estimator became a subclass stored
    its buffers under ``_value_estimator.estimator.`` (a wrapper module); the tensors are the same."""
    old = "_value_estimator.estimator."
    return {("_value_estimator." + k[len(old):] if k.startswith(old) else k): v for k, v in state.items()}


def check_networks_fit(loss, state: dict, what: str) -> None:
    """Raise unless ``state`` (a checkpoint's loss state) has exactly this run's tensors and shapes.

    Needed because ``TD3Loss.load_state_dict`` neither reports missing or unexpected keys of its parameter
    TensorDicts (strict or not) nor fails on them: a checkpoint of other networks would leave these fresh."""
    mine = loss.state_dict()
    bad = [f"{k}: {tuple(v.shape)} there, {tuple(mine[k].shape) if k in mine else 'absent'} here"
           for k, v in state.items() if k not in mine or mine[k].shape != v.shape]
    bad += [f"{k}: absent there" for k in mine if k not in state]
    if bad:
        raise CheckpointError(f"{what}: its networks do not fit this run's (policy options, sizes or slot width "
                         f"differ); {len(bad)} tensors, e.g. " + "; ".join(bad[:3]))


def _check_same_normalizer(ckpt: dict, run, what: str, hint: str) -> None:
    trained_with = ckpt.get("normalizer") is not None
    if trained_with != (run.normalizer is not None):
        raise CheckpointError(f"{what} was trained with rl.normalize_slots={str(trained_with).lower()}; {hint}")


def resume_run(run) -> bool:
    """Continue ``out/checkpoint.pt`` exactly (False if there is none); every check passes before anything loads."""
    path = run.out / CHECKPOINT
    if not path.exists():
        return False
    ckpt = load_checkpoint(path)
    ckpt["loss"] = current_loss_keys(ckpt["loss"])
    check_networks_fit(run.loss, ckpt["loss"], f"resume from {path}")
    if ckpt.get("layout") is not None and ckpt["layout"] != run.layout.to_dict():
        raise CheckpointError(f"resume from {path}: the encoder's layout now ({run.layout.to_dict()}) is not the one "
                              f"the run was trained with ({ckpt['layout']}); pass the same encoder.layout")
    _check_same_normalizer(ckpt, run, str(path), "resume with the same setting")
    replay = load_checkpoint(run.out / ckpt["replay_file"])
    if run.demo_buffer is not None and "demo_buffer" not in replay:
        raise CheckpointError(f"{path} was trained without demonstrations; resume with rl.demo_episodes=0")
    run.loss.load_state_dict(ckpt["loss"])
    run.updater.actor_optim.load_state_dict(ckpt["actor_optim"])
    run.updater.critic_optim.load_state_dict(ckpt["critic_optim"])
    run.state.update(ckpt["state"])
    # the optimiser state carries the old rl.lr: a resume with another rl.lr must get the one it asked for
    run.updater.set_lr(run.lr_drop.current(run.state))
    run.lr_drop.maybe_drop(run.state, run.updater, float(run.state["best_success"]))
    if run.normalizer is not None:
        run.normalizer.load_state_dict(ckpt["normalizer"])
    run.buffer.load_state_dict(replay["buffer"])
    if run.demo_buffer is not None:
        run.demo_buffer.load_state_dict(replay["demo_buffer"])
    torch.set_rng_state(ckpt["rng"]["torch"])
    return True


def warm_start(run, source, init_normalizer: str = "all") -> None:
    """Start from another ``blockrl-train`` run's networks (actor, critics, their targets) and slot normaliser, e.g.
    a 1-object policy for the 2-object task: the attention policies take any number of object slots with the same
    weights. Optimiser state, replay, counters and the exploration schedule start fresh.
    ``init_normalizer``: ``all`` carries every statistic; ``varied`` only those of the features that varied in the
    source, restarting the rest from this run's data (a feature the source only saw constant, such as the tag of an
    object it never saw, sits at the std floor there and normalises to the clip); ``none`` none.
    A flat critic starts a ``policy.critic_form=per_object`` one as its per-object term: that term is the same
    network on a one-object scene, which is what a 1-object run's critic was trained on."""
    if init_normalizer not in INIT_NORMALIZER:
        raise ConfigError(f"init_normalizer={init_normalizer!r}; allowed values are {list(INIT_NORMALIZER)}")
    path = Path(source)
    path = path / CHECKPOINT if path.is_dir() else path
    if not path.exists():
        raise MissingCheckpointError(f"init_from={source}: no blockrl-train checkpoint at {path}")
    ckpt = load_checkpoint(path)
    if "loss" not in ckpt:
        raise CheckpointError(f"init_from={source}: {path} is not a blockrl-train checkpoint (it has no 'loss' state)")
    theirs = (ckpt.get("config") or {}).get("policy", {}).get("_target_")
    ours = (run.cfg.get("policy") or {}).get("_target_")
    if theirs and ours and theirs != ours:
        raise CheckpointError(f"init_from={source} was trained with policy {theirs}; this run uses {ours}")
    state = current_loss_keys(ckpt["loss"])
    if any(".module.term." in k for k in run.loss.state_dict()) and not any(".module.term." in k for k in state):
        state = {flat_critic_as_term(k): v for k, v in state.items()}
    check_networks_fit(run.loss, state, f"init_from={source}")
    _check_same_normalizer(ckpt, run, f"init_from={source}", "use the same setting")
    run.loss.load_state_dict(state)  # only once every check passed: a refused start changes nothing
    what = "networks"
    if run.normalizer is not None and init_normalizer != "none":
        run.normalizer.load_state_dict(ckpt["normalizer"])
        what += " and normaliser"
        if init_normalizer == "varied":
            constant = run.normalizer.constant_features()
            run.normalizer.forget(constant)
            what += f" (the {int(constant.sum())} features constant there restart their statistics)"
    print(f"[blockrl-train] {what} from {path} (trained {ckpt['state']['frames']} frames)")

"""``blockrl-train``: goal-conditioned TD3 + HER on the frozen encoder's slots (paper Sec. 4.2, App. A.3).

    blockrl-train encoder=state policy=bt env.num_objects=1 scale=tiny frames=100000 out=runs/rl-state
    blockrl-train encoder=blockslot encoder.checkpoint=runs/enc/checkpoint.pt policy=bt out=runs/rl

The parts come from :mod:`blockrl.rl` (:func:`~blockrl.rl.run.make_run`); this module is the loop: collect a round
of whole episodes, store it, update, run the hooks (probes, evaluation, ``best.pt``, the lr drop), log, checkpoint,
stop. ``resume=true`` continues ``out/checkpoint.pt`` exactly; a non-finite loss stops the run with a message and
leaves the last good checkpoint untouched.
"""
from __future__ import annotations

import math
import time
import torch

from blockrl.rl.checkpoint import checkpoint_frame, resume_run, warm_start
from blockrl.rl.collect import frames_per_round, make_collector, record_round, updates_due
from blockrl.rl.demonstrations import add_demonstrations
from blockrl.rl.hooks import make_hooks
from blockrl.rl.run import RLRun, make_run
from blockrl.rl.summary import NAME, closing_line, finish
from blockrl.utils.errors import MissingCheckpointError



def start(run: RLRun, resume: bool, logger=None) -> None:
    """Resume ``out/checkpoint.pt``, or start fresh with the configured start options (warm start, demos)."""
    if resume:
        if not resume_run(run):
            raise MissingCheckpointError(f"resume=true but {run.out / 'checkpoint.pt'} does not exist: nothing to "
                                         "resume (drop resume=true to start a new run there)")
        print(f"{NAME} resumed from {run.out}/checkpoint.pt at frame {run.state['frames']}")
        if logger is not None:
            logger.truncate(int(run.state["frames"]))
        return
    if run.cfg.get("init_from"):
        warm_start(run, run.cfg["init_from"], str(run.cfg.get("init_normalizer") or "all"))
    if int(run.rl["demo_episodes"] or 0) > 0 and run.state["frames"] == 0:
        add_demonstrations(run, int(run.rl["demo_episodes"]))


def announce_rounding(run: RLRun) -> None:
    """Frames come in whole collection rounds; say so when ``frames`` is not a multiple of one."""
    per_round = frames_per_round(run)
    if run.task.frames % per_round:
        total = math.ceil(run.task.frames / per_round) * per_round
        print(f"{NAME} frames={run.task.frames} is not a multiple of a collection round ({run.num_envs} envs x "
              f"{run.task.horizon} steps = {per_round} frames): training to {total} frames")


def train(run: RLRun, resume: bool = False, progress: bool = True, logger=None) -> dict:
    """Train ``run`` to its frames (or a stop rule); returns the metrics written to ``out/metrics.json``."""
    from tqdm import tqdm

    start(run, resume, logger)
    if run.state["frames"] >= run.task.frames:
        return finish(run, "done")
    # TorchRL's batched envs change torch's thread count when they start or stop; pin the configured count, so
    # that float reductions (and hence a resumed run) do not depend on when an env was (re)built.
    threads = int(run.cfg.get("threads") or torch.get_num_threads())
    torch.set_num_threads(threads)
    announce_rounding(run)
    bar = tqdm(total=run.task.frames, initial=run.state["frames"], desc="blockrl-train", unit="frame",
               disable=not progress, dynamic_ncols=True)
    hooks, evaluation, checkpoints, stops = make_hooks(run, bar)
    for hook in hooks:  # hooks that set the envs up (the curriculum's stage) do so before the first round
        getattr(hook, "begin", lambda run: None)(run)
    collector = make_collector(run)
    t_start, status = time.time() - float(run.state["elapsed_s"]), "done"
    try:
        run.schedule.apply(run.explore, run.state["episodes"])
        for data in collector:
            torch.set_num_threads(threads)
            t0 = time.time()
            row = record_round(run, data)
            row.update(run.updater.train(updates_due(run, data.numel())))
            row.update(updates=run.state["updates"], lr=run.updater.lr)
            run.schedule.apply(run.explore, run.state["episodes"])
            collector.update_policy_weights_()
            for hook in hooks:
                hook(run, data, row)
            torch.set_num_threads(threads)  # an evaluation env may have changed it too
            run.state["elapsed_s"] = time.time() - t_start
            row.update(minutes=run.state["elapsed_s"] / 60, iter_s=time.time() - t0)
            if logger is not None:
                logger.log(row, step=run.state["frames"])
            run.env.set_seed(run.iteration_seed(run.state["iteration"]))
            checkpoints(run, data, row)
            bar.update(data.numel())
            stop = next((reason for reason in (rule(run, row) for rule in stops) if reason), None)
            if stop:
                checkpoints.ensure(run)
                status = stop
                break
            if run.state["frames"] >= run.task.frames:
                break
    except FloatingPointError as e:
        msg = (f"stopped: {e}. The last good checkpoint ({run.out / 'checkpoint.pt'}, frame "
               f"{checkpoint_frame(run.out)}) was kept; lower rl.lr or check the encoder's slots.")
        print(f"{NAME} {msg}")
        finish(run, "non-finite loss", error=msg)
        raise FloatingPointError(msg) from e
    finally:
        bar.close()
        collector.shutdown()  # (TorchRL raises torch's thread count when batched envs shut down: undo it)
        evaluation.close()
        torch.set_num_threads(threads)
    return finish(run, status)


def plot_learning_curve(out) -> None:
    try:
        from blockrl.viz.curves import plot_curves

        cols = ["train_success", "eval/success_rate", "loss_qvalue", "loss_actor"]
        plot_curves(out / "train.csv", out / "learning_curve.png", y=cols, x="frames")
    except Exception as e:  # noqa: BLE001 - a missing plot must not fail a finished run
        print(f"{NAME} learning curve not drawn ({type(e).__name__}: {e})")


def _main(cfg) -> dict:
    from omegaconf import OmegaConf

    from blockrl.utils.io import prepare_out
    from blockrl.utils.logging import RunLogger

    out = prepare_out(cfg.out)
    config = OmegaConf.to_container(cfg, resolve=True)
    torch.set_num_threads(int(config.get("threads") or torch.get_num_threads()))
    resume = bool(config.get("resume", False))
    logger = RunLogger(out, "train", config=config, use_wandb=bool(config.get("wandb", True)), resume=resume)
    try:
        run = make_run(config, out)
        metrics = train(run, resume=resume, progress=bool(config.get("progress", True)), logger=logger)
        plot_learning_curve(out)
    finally:
        logger.close()
    print(closing_line(out, metrics))
    return metrics


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("train", _main)

if __name__ == "__main__":
    main()

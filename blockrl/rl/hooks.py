"""What the training loop does besides collecting and updating, one small object each: diagnostics probes,
evaluation, ``best.pt``, the learning-rate drop, periodic checkpoints and stop rules.

An iteration hook is called as ``hook(run, data, row)`` after the updates of a collection round (``data``: the
collected batch, ``row``: the ``train.csv`` row being built, which it may extend). A stop rule is called as
``rule(run, row)`` and returns a reason to stop, or None."""
from __future__ import annotations

from blockrl.rl.checkpoint import save_best, save_run
from blockrl.rl.curriculum import Curriculum
from blockrl.rl.diagnostics import actor_critic_probe, done_object_probe
from blockrl.rl.envs import make_env
from blockrl.rl.evaluation import evaluate


def crossed(frames: int, n_frames: int, every: int) -> bool:
    """Did the last ``n_frames`` frames (ending at ``frames``) cross a multiple of ``every``?"""
    return every > 0 and frames // every > (frames - n_frames) // every


class ProbeHook:
    """The learning instruments of :mod:`blockrl.rl.diagnostics` on the round's states, after every round with
    updates; with several objects and a state encoder, also the done-object probe."""

    def __call__(self, run, data, row: dict) -> None:
        if "loss_qvalue" not in row:
            return
        scale = run.task.action_scale
        row.update(actor_critic_probe(run.loss, data, scale, run.normalizer))
        if run.task.num_objects > 1 and hasattr(run.encoder, "encode_goal"):
            row.update(done_object_probe(run.loss, data, run.encoder, scale, run.normalizer))


class EvalHook:
    """Evaluates the deterministic policy every ``every`` frames and after the last round (``every=0``: only then)
    on ``episodes`` goals of the training split with its own envs and seed; writes ``eval/*`` into the row."""

    def __init__(self, every: int, episodes: int, num_envs: int, total_frames: int, progress=None) -> None:
        self.every, self.episodes, self.num_envs, self.total = int(every), int(episodes), int(num_envs), total_frames
        self.env, self.progress = None, progress

    def due(self, frames: int, n_frames: int) -> bool:
        return crossed(frames, n_frames, self.every) or frames >= self.total

    def __call__(self, run, data, row: dict) -> None:
        frames = run.state["frames"]
        if not self.due(frames, data.numel()):
            return
        metrics = self.evaluate(run)
        run.state["last_eval"] = {"frames": frames, **metrics}
        row.update({f"eval/{k}": v for k, v in metrics.items()})
        if self.progress is not None:
            self.progress.set_postfix(success=f"{metrics['success_rate']:.2f}")

    def evaluate(self, run) -> dict:
        task, seed = run.task, run.seed + 10_000
        if self.env is None:
            self.env = make_env(task.env_cfg, run.encoder, num_envs=self.num_envs, horizon=task.eval_horizon,
                                seed=seed, views=task.views, split="train")
        metrics, _ = evaluate(self.env, run.policy, self.episodes, task.eval_horizon, task.radius, seed=seed,
                              progress=True)
        return metrics

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


class BestHook:
    """Keeps ``best.pt``: the networks at the best evaluation success so far."""

    def __call__(self, run, data, row: dict) -> None:
        success = row.get("eval/success_rate")
        if success is not None and success > run.state["best_success"]:
            run.state["best_success"] = success
            save_best(run)


class LrDropHook:
    """Applies ``run.lr_drop`` (:class:`~blockrl.rl.schedule.LrDrop`) to each evaluation."""

    def __call__(self, run, data, row: dict) -> None:
        success = row.get("eval/success_rate")
        if success is not None:
            run.lr_drop.maybe_drop(run.state, run.updater, success)


class CheckpointHook:
    """``checkpoint.pt`` every ``every`` frames, after the last round, and (:meth:`ensure`) when a run stops."""

    def __init__(self, every: int, total_frames: int) -> None:
        self.every, self.total = int(every), total_frames
        self.saved_at = None  # the frame of the checkpoint this hook wrote last

    def __call__(self, run, data, row: dict) -> None:
        frames = run.state["frames"]
        if crossed(frames, data.numel(), self.every) or frames >= self.total:
            self.save(run)

    def save(self, run) -> None:
        save_run(run)
        self.saved_at = run.state["frames"]

    def ensure(self, run) -> None:
        """A checkpoint at the current frame, unless this round's already is one."""
        if self.saved_at != run.state["frames"]:
            self.save(run)


class StopAtSuccess:
    """``rl.stop_success``: stop once an evaluation reaches it."""

    def __init__(self, target: float) -> None:
        self.target = float(target)

    def __call__(self, run, row: dict) -> str | None:
        success = row.get("eval/success_rate", -1.0)
        return f"reached eval success {success:.3f} >= {self.target}" if success >= self.target else None


class TimeLimit:
    """``rl.max_minutes``: a wall-clock budget of the whole run, resumes included."""

    def __init__(self, minutes: float) -> None:
        self.minutes = float(minutes)

    def __call__(self, run, row: dict) -> str | None:
        return f"time limit ({self.minutes} min)" if run.state["elapsed_s"] / 60 >= self.minutes else None


def make_hooks(run, progress=None) -> tuple[list, EvalHook, CheckpointHook, list]:
    """``(iteration hooks, the evaluation hook, the checkpoint hook, stop rules)`` the config asks for."""
    rl, total = run.rl, run.task.frames
    evaluation = EvalHook(rl["eval_every"], rl["eval_episodes"], rl["eval_envs"], total, progress)
    hooks = [ProbeHook(), evaluation, BestHook(), LrDropHook()]
    curriculum = Curriculum.from_config(rl, run.task.env_cfg, run.task.num_objects)
    if curriculum is not None:
        hooks.insert(0, curriculum)
    stops = []
    if rl["stop_success"] is not None:
        stops.append(StopAtSuccess(rl["stop_success"]))
    if rl["max_minutes"] is not None:
        stops.append(TimeLimit(rl["max_minutes"]))
    return hooks, evaluation, CheckpointHook(rl["checkpoint_every"], total), stops

"""``rl.curriculum``: how many objects move per episode, stage by stage, inside one run (not in the paper).

With ``rl.curriculum.moving_objects=[1, 2]`` on 2-object push, training episodes first give one object (drawn per
episode) a goal away from its start while the other's goal is where it stands, as ``env.moving_objects=1`` does;
once the training episodes' success rate over the last ``window`` episodes reaches ``advance_at`` (or the stage has
run ``max_stage_frames`` frames), both objects move. The scene, the slot layout and the replay stay the same, so
the episodes of an earlier stage stay valid 2-object transitions, and EIT, BT and the per-object critic take any
number of moving objects. Why: the one-mover task beside a visible distractor learns at about the 1-object pace
with the per-object critic, while the 2-object task from scratch waits for two objects to be pushed by chance.
Measured on the 2-object MLP with that critic, it gave no gain (docs/rl-defaults.md), so it is off by default.
Evaluation always runs the configured task (``env.moving_objects``, all objects by default).
"""
from __future__ import annotations

from collections.abc import Sequence

from blockrl.utils.errors import ConfigError


def check_stages(stages: Sequence[int], num_objects: int, env_moving_objects: int | None = None) -> tuple[int, ...]:
    """Stages must be non-decreasing mover counts in 1..num_objects that end at the task itself, and
    ``env.moving_objects`` (the probe that fixes the mover count) must be unset."""
    if env_moving_objects is not None:
        raise ConfigError(f"rl.curriculum.moving_objects={list(stages)} and env.moving_objects={env_moving_objects} "
                          "both set how many objects move in training; set one of them")
    try:
        stages = tuple(int(s) for s in stages)
    except (TypeError, ValueError):
        raise ConfigError(f"rl.curriculum.moving_objects={stages!r} must be a list of object counts, e.g. [1, 2]")
    if not stages:
        raise ConfigError("rl.curriculum.moving_objects=[] has no stage; use null to turn the curriculum off")
    bad = [s for s in stages if not 1 <= s <= num_objects]
    if bad:
        raise ConfigError(f"rl.curriculum.moving_objects={list(stages)}: every stage must be in 1..env.num_objects"
                          f"={num_objects}, got {bad}")
    if list(stages) != sorted(stages):
        raise ConfigError(f"rl.curriculum.moving_objects={list(stages)} must not decrease")
    if stages[-1] != num_objects:
        raise ConfigError(f"rl.curriculum.moving_objects={list(stages)} must end at the task, "
                          f"env.num_objects={num_objects} moving objects")
    return stages


class Curriculum:
    """An iteration hook that moves the training envs to the next stage when its rule says so.

    Its state (stage, recent training successes, frames in the stage) lives in ``run.state["curriculum"]``, so a
    checkpoint carries it and ``resume=true`` continues the same stage; :meth:`begin` sets the envs before the
    first round."""

    def __init__(self, stages: Sequence[int], advance_at: float, window: int, max_stage_frames: int | None,
                 num_objects: int, env_moving_objects: int | None = None) -> None:
        self.stages = check_stages(stages, num_objects, env_moving_objects)
        if not 0.0 < float(advance_at) <= 1.0:
            raise ConfigError(f"rl.curriculum.advance_at={advance_at} must be in (0, 1]")
        if int(window) < 1:
            raise ConfigError(f"rl.curriculum.window={window} must be >= 1 episode")
        if max_stage_frames is not None and int(max_stage_frames) < 1:
            raise ConfigError(f"rl.curriculum.max_stage_frames={max_stage_frames} must be >= 1 (or null)")
        self.advance_at, self.window = float(advance_at), int(window)
        self.max_stage_frames = None if max_stage_frames is None else int(max_stage_frames)

    @classmethod
    def from_config(cls, rl: dict, env_cfg: dict, num_objects: int) -> "Curriculum | None":
        cur = rl.get("curriculum") or {}
        if cur.get("moving_objects") is None:
            return None
        return cls(cur["moving_objects"], cur.get("advance_at", 0.5), cur.get("window", 40),
                   cur.get("max_stage_frames"), num_objects, env_cfg.get("moving_objects"))

    @staticmethod
    def state(run) -> dict:
        return run.state.setdefault("curriculum", {"stage": 0, "recent": [], "stage_frames": 0, "advanced_at": []})

    def movers(self, run) -> int:
        return self.stages[self.state(run)["stage"]]

    def begin(self, run) -> None:
        set_moving_objects(run.env, self.movers(run))

    def __call__(self, run, data, row: dict) -> None:
        st = self.state(run)
        done = data["next", "done"].squeeze(-1)
        st["recent"] = (st["recent"] + data["next", "is_success"].squeeze(-1)[done].float().tolist())[-self.window:]
        st["stage_frames"] += data.numel()
        rate = sum(st["recent"]) / len(st["recent"]) if st["recent"] else 0.0
        row.update({"curriculum/moving_objects": self.movers(run), "curriculum/recent_success": rate})
        if st["stage"] + 1 >= len(self.stages):
            return
        if len(st["recent"]) >= self.window and rate >= self.advance_at:
            why = f"training success {rate:.2f} over the last {self.window} episodes"
        elif self.max_stage_frames and st["stage_frames"] >= self.max_stage_frames:
            why = f"{st['stage_frames']} frames in the stage, rl.curriculum.max_stage_frames={self.max_stage_frames}"
        else:
            return
        st["stage"] += 1
        st["recent"], st["stage_frames"] = [], 0
        st["advanced_at"].append(int(run.state["frames"]))
        set_moving_objects(run.env, self.movers(run))
        print(f"blockrl-train curriculum: {self.movers(run)} moving objects from frame {run.state['frames']} ({why})")


def set_moving_objects(env, n: int) -> None:
    """Set the mover count of every sub-env of a run's ``TransformedEnv(SerialEnv|ParallelEnv(...))``; it takes
    effect at each env's next reset (every collection round starts with one)."""
    batched = env.base_env
    if batched.is_closed:
        batched.start()
    batched.set_moving_objects(int(n))

"""rl.curriculum: one mover, then all, inside one run; the stage survives resume; bad stages are refused early."""
import pytest
import torch
from tensordict import TensorDict

from blockrl.cli.train import train
from blockrl.config import ConfigError
from blockrl.rl.curriculum import Curriculum, check_stages
from blockrl.rl.run import make_run
from test_train import make_cfg


def _cfg(frames, **curriculum):
    cfg = make_cfg(frames=frames, eval_every=0, checkpoint_every=12,
                   curriculum={"moving_objects": [1, 2], "advance_at": 0.5, "window": 40,
                               "max_stage_frames": None, **curriculum})
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 2, "render": False, "horizon": 6}
    cfg["encoder"].update(num_objects=2)
    return cfg


class _Rows:
    """The loop's logger interface, keeping the rows."""

    def __init__(self):
        self.rows = []

    def log(self, row, step):
        self.rows.append(dict(row))

    def truncate(self, frames):
        self.rows = [r for r in self.rows if r["frames"] <= frames]


def test_envs_move_one_object_then_both_and_resume_keeps_the_stage(tmp_path, monkeypatch):
    from blockrl.envs import FrankaPushEnv

    resets, reset = [], FrankaPushEnv._reset
    monkeypatch.setattr(FrankaPushEnv, "_reset", lambda self, *a, **k: resets.append(self.moving_objects) or
                        reset(self, *a, **k))
    monkeypatch.setattr("blockrl.rl.hooks.EvalHook.__call__", lambda *a: None)  # evaluation runs the whole task
    cfg = _cfg(frames=12, max_stage_frames=24)  # a round is 2 envs x 6 steps = 12 frames
    run, log = make_run(cfg, tmp_path), _Rows()
    resets.clear()
    train(run, progress=False, logger=log)
    assert [r["curriculum/moving_objects"] for r in log.rows] == [1] and run.state["curriculum"]["stage"] == 0
    assert set(resets) == {1}

    again = make_run({**cfg, "frames": 36}, tmp_path)
    resets.clear()
    train(again, resume=True, progress=False, logger=log)
    assert [r["curriculum/moving_objects"] for r in log.rows] == [1, 1, 2]
    assert again.state["curriculum"]["advanced_at"] == [24]  # the stage's frames carried over the resume
    assert resets[0] == 1 and resets[-1] == 2 and sorted(resets) == resets  # one mover, then both


def test_a_one_mover_stage_gives_one_object_a_goal_at_its_start(tmp_path):
    run = make_run(_cfg(frames=12), tmp_path)
    Curriculum.from_config(run.rl, run.task.env_cfg, 2).begin(run)
    data = run.env.rollout(run.task.horizon, break_when_any_done=False)
    start = data["achieved_goal"][:, 0]  # [envs, objects, 2] at the first step
    off = (data["desired_goal"][:, 0] - start).norm(dim=-1)
    assert ((off < 1e-6).sum(-1) == 1).all()  # exactly one object per episode stays put


def _round(successes):
    n = len(successes)
    done = torch.ones(n, 1, 1, dtype=torch.bool)
    nxt = TensorDict({"done": done, "is_success": torch.tensor(successes).view(n, 1, 1)}, [n, 1])
    return TensorDict({"next": nxt}, [n, 1])


class _Run:
    def __init__(self):
        self.state = {"frames": 0}
        self.env = None


def test_the_stage_advances_once_the_window_of_training_episodes_reaches_the_rate(monkeypatch):
    calls = []
    monkeypatch.setattr("blockrl.rl.curriculum.set_moving_objects", lambda env, n: calls.append(n))
    cur = Curriculum([1, 2], advance_at=0.5, window=4, max_stage_frames=None, num_objects=2)
    run, row = _Run(), {}
    cur(run, _round([True, True]), row)  # half a window: not yet, however good
    assert calls == [] and row["curriculum/moving_objects"] == 1
    cur(run, _round([False, False]), row)  # a full window at 0.5
    assert calls == [2] and run.state["curriculum"]["stage"] == 1 and run.state["curriculum"]["recent"] == []
    cur(run, _round([True] * 4), row)  # the last stage stays
    assert calls == [2] and row["curriculum/moving_objects"] == 2


@pytest.mark.parametrize("stages, k, env_moving, match", [
    ([1, 3], 2, None, r"every stage must be in 1..env.num_objects=2, got \[3\]"),
    ([2, 1], 2, None, "must not decrease"),
    ([1], 2, None, "must end at the task"),
    ([], 2, None, "has no stage"),
    ([1, 2], 2, 1, "both set how many objects move"),
])
def test_bad_stages_are_refused(stages, k, env_moving, match):
    with pytest.raises(ConfigError, match=match):
        check_stages(stages, k, env_moving)


def test_bad_rule_values_are_refused():
    with pytest.raises(ConfigError, match="advance_at=0"):
        Curriculum([1, 2], advance_at=0, window=4, max_stage_frames=None, num_objects=2)
    with pytest.raises(ConfigError, match="window=0"):
        Curriculum([1, 2], advance_at=0.5, window=0, max_stage_frames=None, num_objects=2)

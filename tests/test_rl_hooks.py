"""blockrl.rl's small parts, each alone: the hooks' schedules, stop rules, the lr drop, exploration's schedule,
updates per round, the rounding note and the closing line."""
from types import SimpleNamespace

import pytest
import torch
from tensordict.nn import TensorDictModule

from blockrl.rl.collect import updates_due
from blockrl.rl.exploration import ExplorationPolicy, ExplorationSchedule, linear_decay
from blockrl.rl.hooks import BestHook, CheckpointHook, EvalHook, LrDropHook, StopAtSuccess, TimeLimit, crossed
from blockrl.rl.schedule import LrDrop
from blockrl.rl.summary import closing_line


class Data:
    def __init__(self, n):
        self.n = n

    def numel(self):
        return self.n


class Updater:
    def __init__(self, lr):
        self.lr = lr

    def set_lr(self, lr):
        self.lr = lr


def fake_run(**state):
    return SimpleNamespace(state={"frames": 0, "episodes": 0, "best_success": -1.0, "lr_dropped_at": None,
                                  "elapsed_s": 0.0, "last_eval": None, **state}, updater=Updater(5e-4))


def test_crossed_marks_the_rounds_that_pass_a_multiple():
    assert crossed(60, 60, 50) and not crossed(90, 30, 50) and crossed(100, 30, 50)
    assert not crossed(100, 30, 0)  # every=0: never periodic


def test_eval_hook_is_due_periodically_and_always_after_the_last_round():
    hook = EvalHook(every=100, episodes=2, num_envs=2, total_frames=300)
    assert [f for f in range(60, 301, 60) if hook.due(f, 60)] == [120, 240, 300]
    only_end = EvalHook(every=0, episodes=2, num_envs=2, total_frames=300)  # rl.eval_every=0: once, at the end
    assert [f for f in range(60, 301, 60) if only_end.due(f, 60)] == [300]


def test_eval_hook_writes_the_row_and_the_last_evaluation(monkeypatch):
    hook = EvalHook(every=60, episodes=2, num_envs=2, total_frames=120)
    monkeypatch.setattr(EvalHook, "evaluate", lambda self, run: {"success_rate": 0.5, "avg_obj_dist": 0.1})
    run, row = fake_run(frames=60), {}
    hook(run, Data(60), row)
    assert row == {"eval/success_rate": 0.5, "eval/avg_obj_dist": 0.1}
    assert run.state["last_eval"] == {"frames": 60, "success_rate": 0.5, "avg_obj_dist": 0.1}
    run.state["frames"], row = 90, {}
    hook(run, Data(30), row)
    assert row == {}  # not due


def test_best_hook_saves_only_on_a_strictly_better_evaluation(monkeypatch):
    saved = []
    monkeypatch.setattr("blockrl.rl.hooks.save_best", lambda run: saved.append(run.state["frames"]))
    run, hook = fake_run(), BestHook()
    for frames, success in [(10, 0.25), (20, 0.5), (30, 0.5), (40, 0.25), (50, None), (60, 0.75)]:
        run.state["frames"] = frames
        hook(run, Data(10), {} if success is None else {"eval/success_rate": success})
    assert saved == [10, 20, 60] and run.state["best_success"] == 0.75


def test_lr_drop_fires_once_at_the_first_evaluation_that_reaches_it(capsys):
    run = fake_run(frames=40)
    run.lr_drop = LrDrop(5e-4, at_success=0.8, drop_lr=1e-4)
    hook = LrDropHook()
    hook(run, Data(10), {"eval/success_rate": 0.7})
    assert run.updater.lr == 5e-4 and run.state["lr_dropped_at"] is None
    hook(run, Data(10), {"eval/success_rate": 0.8})
    assert run.updater.lr == 1e-4 and run.state["lr_dropped_at"] == 40
    run.state["frames"] = 80
    hook(run, Data(10), {"eval/success_rate": 0.9})
    assert run.state["lr_dropped_at"] == 40  # once only
    assert run.lr_drop.current(run.state) == 1e-4 and LrDrop(5e-4).current(run.state) == 5e-4
    assert "lr 0.0005 -> 0.0001 from frame 40" in capsys.readouterr().out


@pytest.mark.parametrize("kwargs, match", [({"at_success": 1.5}, "at_success"), ({"drop_lr": 0.0}, "lr_drop.lr")])
def test_lr_drop_refuses_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LrDrop(5e-4, **kwargs)


def test_checkpoint_hook_saves_on_schedule_and_at_the_end(monkeypatch):
    saved = []
    monkeypatch.setattr("blockrl.rl.hooks.save_run", lambda run: saved.append(run.state["frames"]))
    run, hook = fake_run(), CheckpointHook(every=100, total_frames=300)
    for frames in range(60, 301, 60):
        run.state["frames"] = frames
        hook(run, Data(60), {})
    assert saved == [120, 240, 300]
    hook.ensure(run)  # a stop in a round that already saved writes nothing more
    assert saved == [120, 240, 300]
    run.state["frames"] = 360
    hook.ensure(run)
    assert saved == [120, 240, 300, 360]


def test_stop_rules():
    run = fake_run(elapsed_s=600.0)
    assert StopAtSuccess(0.9)(run, {"eval/success_rate": 0.95}).startswith("reached eval success 0.950")
    assert StopAtSuccess(0.9)(run, {"eval/success_rate": 0.85}) is None and StopAtSuccess(0.9)(run, {}) is None
    assert TimeLimit(10)(run, {}) == "time limit (10.0 min)" and TimeLimit(11)(run, {}) is None


def test_exploration_schedule_follows_ecrl_decay_and_warmup():
    sched = ExplorationSchedule(0.2, 0.3, warmup_episodes=4, decay={"final_fraction": 0.5, "epoch_episodes": 10,
                                                                     "start_epochs": None, "end_epochs": None},
                                num_objects=1)
    assert (sched.start, sched.end) == (100, 200)  # ECRL: 10K and 10(K+1) epochs
    explore = ExplorationPolicy(TensorDictModule(torch.nn.Identity(), ["slots"], ["action"]), action_dim=3)
    for episodes in (0, 3, 4, 100, 150, 250):
        sched.apply(explore, episodes)
        assert explore.random == (episodes < 4)
        assert explore.sigma == pytest.approx(linear_decay(0.2, episodes, 100, 200, 0.5))
        assert explore.epsilon == pytest.approx(linear_decay(0.3, episodes, 100, 200, 0.5))
    assert explore.sigma == pytest.approx(0.1) and explore.epsilon == pytest.approx(0.15)


def test_updates_due_after_warmup_only():
    run = SimpleNamespace(state={"episodes": 1}, rl={"warmup_episodes": 2, "utd_ratio": 0.5}, buffer=[1])
    assert updates_due(run, 60) == 0
    run.state["episodes"] = 2
    assert updates_due(run, 60) == 30
    run.buffer = []
    assert updates_due(run, 60) == 0


def test_closing_line_names_the_result_and_a_run_without_updates():
    m = {"status": "done", "frames": 60, "updates": 0, "final_eval": None, "best_eval_success": -1.0}
    assert closing_line("runs/x", m) == ("[blockrl-train] done: 60 frames, 0 updates, no evaluation; no update was "
                                         "made (the run ended within warm-up) -> runs/x")
    m.update(updates=30, final_eval={"success_rate": 0.5}, best_eval_success=0.75)
    assert closing_line("runs/x", m) == ("[blockrl-train] done: 60 frames, 30 updates, eval success 0.500 "
                                         "(best 0.750) -> runs/x")


def test_checkpoints_from_before_the_split_name_the_estimator_buffers_as_today():
    from blockrl.rl.checkpoint import current_loss_keys

    old = {"_value_estimator.estimator.gamma": torch.tensor(0.98), "actor_network_params.module.w": torch.ones(2)}
    assert current_loss_keys(old).keys() == {"_value_estimator.gamma", "actor_network_params.module.w"}
    assert current_loss_keys(current_loss_keys(old)) == current_loss_keys(old)


def test_an_image_encoder_is_refused_on_views_of_another_size():
    """scale=cpu encoders learn 32x32 views; an env rendering 64x64 would feed them slots they never made."""
    from blockrl.rl.run import check_views
    from blockrl.utils.errors import ConfigError

    class ImageEncoder:
        layout = None
        trained_views = {"image_size": [32, 32]}

        def encode(self, pixels, cam_extrinsics, cam_intrinsics):
            return pixels

    with pytest.raises(ConfigError, match=r"^env.image_size=64, but the encoder was pretrained on 32x32 views: "
                                          r"pass env.image_size=32"):
        check_views({"image_size": 64}, ImageEncoder())
    check_views({"image_size": 32}, ImageEncoder())
    unrecorded = ImageEncoder()
    unrecorded.trained_views = None  # checkpoints written before the size was recorded
    check_views({"image_size": 64}, unrecorded)


FRANKA_VIEWS = {"camera_target": [-0.1, 0.0, 0.02], "azimuth": [-90.0, 90.0], "elevation": [35.0, 65.0],
                "radius": [0.6, 0.8], "fovy": 45.0, "fixed_views": ["front", "left", "right"]}


def _image_encoder(camera_set="random", cameras=FRANKA_VIEWS):
    class ImageEncoder:
        layout = None
        trained_views = {"image_size": [32, 32], "camera_set": camera_set, "cameras": cameras}

        def encode(self, pixels, cam_extrinsics, cam_intrinsics):
            return pixels

    return ImageEncoder()


def test_the_rl_cameras_lie_inside_franka3d_s_hemisphere_and_other_views_are_refused():
    """franka3d's encoders train on hemisphere views; the push env's front/left/right cameras are inside it (each
    within the ranges around the dataset's target), while a camera set outside it is refused in one line."""
    from blockrl.envs.cameras import HemisphereSampler, fixed_camera, spherical_coords, views_outside
    from blockrl.rl.run import check_views
    from blockrl.utils.errors import ConfigError

    az, el, r = spherical_coords(fixed_camera("left").position, FRANKA_VIEWS["camera_target"])
    assert -90 <= az <= 90 and 35 <= el <= 65 and 0.6 <= r <= 0.8
    check_views({"image_size": 32, "cameras": ["front", "left", "right"]}, _image_encoder())
    check_views({"image_size": 32, "cameras": ["random:3"]}, _image_encoder())  # the env's sampler = the dataset's
    narrow = dict(FRANKA_VIEWS, elevation=[50.0, 65.0])  # the fixed cameras sit at ~40 degrees
    with pytest.raises(ConfigError, match=r"^env.cameras: the encoder was pretrained on hemisphere views "
                                          r"\(azimuth \[-90.0, 90.0\], elevation \[50.0, 65.0\].*front \(azimuth 0"):
        check_views({"image_size": 32, "cameras": ["front", "left", "right"]}, _image_encoder(cameras=narrow))
    with pytest.raises(ConfigError, match=r"the fixed views \['front'\].*random \(azimuth"):
        check_views({"image_size": 32, "cameras": ["random:2"]},
                    _image_encoder("fixed", dict(FRANKA_VIEWS, fixed_views=["front"])))
    wide = HemisphereSampler(radius=(0.6, 1.2))
    assert views_outside((), wide, FRANKA_VIEWS) and not views_outside((), HemisphereSampler(), FRANKA_VIEWS)
    assert views_outside(("front",), None, FRANKA_VIEWS, "fixed") == []
    check_views({"image_size": 32, "cameras": ["random:2"]}, _image_encoder(cameras=None))  # not recorded: no check

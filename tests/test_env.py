"""FrankaPushEnv: its keys and specs, TorchRL spec checks, determinism, errors, state-only mode, reward/success."""
import functools

import numpy as np
import pytest
import torch
from torchrl.envs import ParallelEnv, SerialEnv
from torchrl.envs.utils import check_env_specs

import blockrl  # noqa: F401  (sets MUJOCO_GL, import order)
from blockrl.envs import FrankaPushEnv
from blockrl.envs.task import SUCCESS_RADIUS, goal_distance, horizon_for, is_success, push_reward

S = 24  # tiny images keep the tests fast


def make(**kw):
    kw.setdefault("image_size", S)
    return FrankaPushEnv(**kw)


@pytest.fixture(scope="module")
def env():
    e = make()
    yield e
    e.close()


def test_keys_shapes_dtypes(env):
    td = env.reset()
    V, K = 3, 2
    expected = {
        "pixels": ((V, S, S, 3), torch.uint8),
        "goal_pixels": ((V, S, S, 3), torch.uint8),
        "cam_extrinsics": ((V, 4, 4), torch.float32),
        "cam_intrinsics": ((V, 3, 3), torch.float32),
        "segmentation": ((V, S, S), torch.uint8),
        "achieved_goal": ((K, 2), torch.float32),
        "desired_goal": ((K, 2), torch.float32),
        "object_pos": ((K, 3), torch.float32),
        "object_factors": ((K, 3), torch.int64),
        "ee_pos": ((3,), torch.float32),
        "is_success": ((1,), torch.bool),
        "off_table": ((1,), torch.bool),
        "done": ((1,), torch.bool),
        "terminated": ((1,), torch.bool),
        "truncated": ((1,), torch.bool),
    }
    for key, (shape, dtype) in expected.items():
        assert td[key].shape == shape and td[key].dtype == dtype, key
    td["action"] = torch.tensor([0.5, 0.0, 0.0])
    nxt = env.step(td)["next"]
    for key, (shape, dtype) in expected.items():
        assert nxt[key].shape == shape and nxt[key].dtype == dtype, key
    assert nxt["reward"].shape == (1,) and nxt["reward"].dtype == torch.float32
    assert env.action_spec.shape == (3,)
    assert (env.action_spec.space.low == -1).all() and (env.action_spec.space.high == 1).all()
    np.testing.assert_array_equal(nxt["goal_pixels"], td["goal_pixels"])
    # the goal image differs from the start (objects elsewhere, robot parked)
    assert (td["goal_pixels"] != td["pixels"]).any()
    assert env.horizon == 50 and env.success_radius == SUCCESS_RADIUS == 0.04


def test_check_env_specs_env_and_serial(env):
    check_env_specs(env)
    serial = SerialEnv(2, functools.partial(FrankaPushEnv, image_size=16, num_objects=1))
    check_env_specs(serial)
    r = serial.rollout(3)
    assert r["next", "pixels"].shape == (2, 3, 3, 16, 16, 3)
    serial.close()


@pytest.mark.slow
def test_check_env_specs_parallel():
    penv = ParallelEnv(2, functools.partial(FrankaPushEnv, image_size=16, num_objects=1))
    check_env_specs(penv)
    penv.close()


@pytest.mark.slow
def test_parallel_state_only():
    penv = ParallelEnv(2, functools.partial(FrankaPushEnv, render=False, num_objects=1))
    check_env_specs(penv)
    r = penv.rollout(4)
    assert r["next", "object_pos"].shape == (2, 4, 1, 3)
    penv.close()


def _rollout(e, actions):
    td = e.reset()
    out = [td.clone()]
    for a in actions:
        td["action"] = a
        td = e.step(td)
        out.append(td["next"].clone())
        td = e.step_mdp(td) if hasattr(e, "step_mdp") else td["next"]
    return out


def test_same_seed_same_pixels_and_positions():
    actions = [torch.tensor(a) for a in np.random.default_rng(0).uniform(-1, 1, size=(4, 3)).astype(np.float32)]
    a, b = make(seed=7), make(seed=7)
    ra, rb = _rollout(a, actions), _rollout(b, actions)
    for x, y in zip(ra, rb):
        for key in ("pixels", "goal_pixels", "segmentation", "object_pos", "ee_pos", "desired_goal"):
            torch.testing.assert_close(x[key], y[key], rtol=0, atol=0)
    c = make(seed=8)
    assert not torch.equal(c.reset()["desired_goal"], ra[0]["desired_goal"])
    # re-seeding a used env reproduces a fresh one
    a.set_seed(7)
    again = _rollout(a, actions)
    for x, y in zip(ra, again):
        torch.testing.assert_close(x["pixels"], y["pixels"], rtol=0, atol=0)
        torch.testing.assert_close(x["object_pos"], y["object_pos"], rtol=0, atol=0)
    for e in (a, b, c):
        e.close()


@pytest.mark.parametrize(
    "action, match",
    [
        (torch.tensor([float("nan"), 0.0, 0.0]), "finite"),
        (torch.tensor([0.0, float("inf"), 0.0]), "finite"),
        (torch.zeros(2), "shape"),
        (torch.zeros(1, 3), "shape"),
    ],
)
def test_bad_actions_raise(env, action, match):
    td = env.reset()
    td["action"] = action
    with pytest.raises(ValueError, match=match):
        env._step(td)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(split="heldout"), "split"),
        (dict(cameras=("front", "top")), "camera"),
        (dict(cameras="random:x"), "random:N"),
        (dict(shapes=("cube", "pyramid")), "shape"),
        (dict(num_objects=7), "num_objects"),
    ],
)
def test_bad_names_raise_with_allowed_values(kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        make(render=False, **kwargs)
    if match in ("split", "camera", "shape"):
        assert "allowed values" in str(err.value)


def test_state_only_env_has_no_pixels_and_no_gl():
    e = make(render=False, num_objects=3)
    check_env_specs(e)
    r = e.rollout(5)
    keys = set(r.keys(True, True))
    for k in ("pixels", "goal_pixels", "segmentation", "cam_extrinsics"):
        assert k not in keys and ("next", k) not in keys
    assert r["next", "object_pos"].shape == (5, 3, 3)
    assert not e.scene.has_gl_context
    assert e.scene.physics._contexts is None  # dm_control never created a GL context
    e.close()


def test_reward_and_success_values():
    e = make(render=False, num_objects=2)
    td = e.reset()
    td["action"] = torch.zeros(3)
    nxt = e.step(td)["next"]
    ag, dg = nxt["achieved_goal"], nxt["desired_goal"]
    expected = -(ag - dg).norm(dim=-1).mean()
    assert nxt["reward"].item() == pytest.approx(expected.item(), abs=1e-6)
    torch.testing.assert_close(push_reward(ag, dg).reshape(1), nxt["reward"])
    assert nxt["is_success"].item() == is_success(ag, dg).item()
    # put the objects on their goals: reward ~ 0 and success
    e.scene.set_object_poses(dg.numpy().astype(np.float64))
    nxt = e.step(td)["next"]
    assert nxt["is_success"].item() and nxt["reward"].item() > -0.01
    assert not nxt["done"].item()  # no termination on success by default
    # one object 3 cm off its goal: still success (R = 0.04); 5 cm: not
    goal = dg.numpy().astype(np.float64)
    e.scene.set_object_poses(goal + np.array([[0.03, 0.0], [0.0, 0.0]]))
    assert e.step(td)["next", "is_success"].item()
    e.scene.set_object_poses(goal + np.array([[0.05, 0.0], [0.0, 0.0]]))
    assert not e.step(td)["next", "is_success"].item()
    e.close()


def test_reward_and_success_are_the_float64_formulas_of_the_object_positions():
    """The env scores MuJoCo's float64 positions exactly as its own inline numpy did before the task functions
    moved to blockrl.envs.task: reward = float32(-mean ||xy - goal||), success = all(||xy - goal|| < R)."""
    e = make(render=False, num_objects=3, seed=5)
    td = e.reset()
    td["action"] = torch.zeros(3)
    goal = td["desired_goal"].numpy().astype(np.float64)
    rng = np.random.default_rng(0)
    seen_success = set()
    for offsets in [rng.uniform(-0.05, 0.05, size=(3, 2)) for _ in range(12)] + [np.full((3, 2), 0.02)]:
        e.scene.set_object_poses(goal + offsets)
        nxt = e.step(td)["next"]
        pos = e.scene.object_positions()  # float64, where the step left them
        dist = np.sqrt(((pos[:, :2] - e._goal_xy) ** 2).sum(-1))
        assert nxt["reward"].dtype == torch.float32
        assert nxt["reward"].item() == np.float32(-dist.mean())
        assert nxt["is_success"].item() == bool((dist < 0.04).all())
        seen_success.add(nxt["is_success"].item())
    assert seen_success == {True, False}
    e.close()


def test_task_functions_match_numpy_for_torch_and_numpy_inputs():
    g = torch.Generator().manual_seed(0)
    ach, des = torch.rand(64, 3, 2, generator=g) * 0.1, torch.rand(64, 3, 2, generator=g) * 0.1
    a64, d64 = ach.double().numpy(), des.double().numpy()
    ref = np.linalg.norm(a64 - d64, axis=-1)
    # numpy in, numpy out (float64, bit for bit); torch in, torch out (the input's dtype)
    np.testing.assert_array_equal(goal_distance(a64, d64), ref)
    np.testing.assert_array_equal(push_reward(a64, d64), -ref.mean(-1))
    np.testing.assert_array_equal(is_success(a64, d64, 0.05), (ref < 0.05).all(-1))
    d32 = goal_distance(ach, des)
    assert d32.dtype == torch.float32 and d32.shape == (64, 3)
    torch.testing.assert_close(d32, torch.from_numpy(ref).float())
    assert torch.equal(d32, torch.linalg.vector_norm(des - ach, dim=-1))  # the replay's formula before
    assert torch.equal(d32, (ach - des).norm(dim=-1))  # the env module's torch formula before
    assert torch.equal(push_reward(ach, des), -d32.mean(-1))
    assert torch.equal(is_success(ach, des, 0.05), (d32 < 0.05).all(-1))
    # a trailing z is ignored; the radius is strict
    z = torch.cat([ach, torch.ones(64, 3, 1)], -1)
    assert torch.equal(goal_distance(z, des), d32)
    assert not is_success(torch.zeros(1, 2), torch.tensor([[0.04, 0.0]]), 0.04).item()


def test_horizon_is_ecrls_table_and_50_steps_per_object_beyond_three():
    assert [horizon_for(k) for k in (1, 2, 3, 4, 5)] == [30, 50, 100, 150, 200]
    assert horizon_for(2, 7) == 7
    for kw, expected in (({"num_objects": 1}, 30), ({"num_objects": 4}, 150), ({"num_objects": 4, "horizon": 12}, 12)):
        e = make(render=False, **kw)
        assert e.horizon == expected
        e.close()
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        horizon_for(2, 0)
    with pytest.raises(ValueError, match="num_objects must be >= 1"):
        horizon_for(0)


def test_success_terminates_when_asked():
    e = make(render=False, num_objects=1, terminate_on_success=True)
    td = e.reset()
    e.scene.set_object_poses(td["desired_goal"].numpy().astype(np.float64))
    td["action"] = torch.zeros(3)
    nxt = e.step(td)["next"]
    assert nxt["terminated"].item() and nxt["done"].item() and not nxt["truncated"].item()
    e.close()


def test_object_off_the_table_truncates_with_flag():
    e = make(render=False, num_objects=2)
    td = e.reset()
    td["action"] = torch.zeros(3)
    assert not e.step(td)["next", "off_table"].item()
    e.scene.set_object_poses(np.array([[0.0, 0.0, -0.3], [0.1, 0.1, 0.0175]]))
    nxt = e.step(td)["next"]
    assert nxt["off_table"].item() and nxt["truncated"].item() and nxt["done"].item()
    assert not nxt["terminated"].item()
    e.close()


def test_actions_move_the_end_effector_by_the_scale():
    e = make(render=False, num_objects=1)
    td = e.reset()
    ee0 = td["ee_pos"].clone()
    td["action"] = torch.tensor([1.0, 0.0, 0.0])
    ee1 = e.step(td)["next", "ee_pos"]
    assert (ee1[0] - ee0[0]).item() == pytest.approx(0.125, abs=0.01)
    assert abs((ee1[1] - ee0[1]).item()) < 0.01
    e.close()


def test_random_cameras_change_per_episode():
    e = make(cameras="random:2", num_objects=1)
    a = e.reset()
    b = e.reset()
    assert a["pixels"].shape == (2, S, S, 3)
    assert not torch.equal(a["cam_extrinsics"], b["cam_extrinsics"])
    torch.testing.assert_close(a["cam_intrinsics"], b["cam_intrinsics"])
    e.close()


def test_splits_spawn_their_own_factors():
    from blockrl.envs.attributes import COLOR_NAMES, SHAPES, UNSEEN_COLORS

    e = make(render=False, split="ood", num_objects=3)
    for _ in range(5):
        f = e.reset()["object_factors"]
        assert all(COLOR_NAMES[c] in UNSEEN_COLORS for c in f[:, 2].tolist())
        assert all(SHAPES[s] in ("cube", "cylinder", "cone") for s in f[:, 0].tolist())
    e.close()


def test_goal_pixels_show_the_objects_at_the_goal():
    from blockrl.envs.cameras import project

    e = make(image_size=64, num_objects=2)
    td = e.reset()
    rgb, seg = e.render_goal()
    np.testing.assert_array_equal(rgb, td["goal_pixels"].numpy())  # goal_pixels is this goal scene
    torch.testing.assert_close(torch.as_tensor(e.scene.object_positions(), dtype=torch.float32), td["object_pos"])
    half = e.scene.object_half_extents()
    goal = np.c_[td["desired_goal"].numpy(), half]
    for v in range(3):
        uv, _ = project(goal, td["cam_extrinsics"][v].double().numpy(), td["cam_intrinsics"][v].double().numpy())
        for i, (u, vv) in enumerate(uv):
            assert seg[v, int(vv), int(u)] == 2 + i
    # and the start view shows them at the start positions
    start_seg = td["segmentation"].numpy()
    for v in range(3):
        uv, _ = project(td["object_pos"].double().numpy(), td["cam_extrinsics"][v].double().numpy(),
                        td["cam_intrinsics"][v].double().numpy())
        for i, (u, vv) in enumerate(uv):
            assert start_seg[v, int(vv), int(u)] == 2 + i
    e.close()


def test_blockrl_render_writes_png_and_metrics(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "blockrl.cli.render", f"out={out}", "env.split=ood", "env.image_size=16",
           "env.cameras=random:2", "env.num_objects=1", "scale_up=1"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    from PIL import Image

    img = np.asarray(Image.open(out / "render.png"))
    assert img.ndim == 3 and img.shape[0] > 2 * 16 and img.shape[1] > 4 * 16
    metrics = json.loads((out / "metrics.json").read_text())
    ep = metrics["episodes"][0]
    assert ep["split"] == "ood" and len(ep["cameras"]) == 2
    assert ep["objects"][0]["color"] in ("pink", "lime", "navy", "teal", "olive", "maroon")
    xy, goal = np.asarray(ep["object_pos"])[:, :2], np.asarray(ep["desired_goal"])
    assert ep["reward"] == pytest.approx(-np.linalg.norm(xy - goal, axis=-1).mean(), abs=1e-6) and ep["reward"] < 0


def test_env_config_instantiates_with_the_documented_defaults():
    import inspect
    from pathlib import Path

    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    import blockrl.envs.attributes as A

    cfg = OmegaConf.load(Path(blockrl.__file__).parent / "conf" / "env" / "franka_push.yaml")
    cfg.seed = 1
    assert cfg._target_ == "blockrl.envs.FrankaPushEnv"
    assert [tuple(p) for p in cfg.heldout_pairs] == list(A.DEFAULT_HELDOUT_PAIRS)
    params = inspect.signature(FrankaPushEnv.__init__).parameters
    for key, value in OmegaConf.to_container(cfg, resolve=True).items():  # image_size: the scale's, else 64
        if key in ("_target_", "seed", "camera_sampler", "heldout_pairs"):
            continue
        assert key in params, key
        default = params[key].default
        if isinstance(default, tuple):
            default = list(default)
        assert value == default, (key, value, default)
    env = instantiate(cfg, render=False)
    assert env.reset()["object_pos"].shape == (2, 3)
    env.close()


def test_a_full_speed_push_moves_the_object_with_the_tip_not_off_the_table():
    """The servo targets are ramped over the control period: a full action through an object pushes it along
    (before the ramp, the tip whipped at metres per second and flung objects 25 cm or off the table)."""
    e = make(render=False, num_objects=1)
    td = e.reset()
    tip = td["ee_pos"].numpy()
    e.scene.set_object_poses(np.array([[tip[0] + 0.06, tip[1]]]))
    x0 = e.scene.object_positions()[0, 0]
    for _ in range(2):
        td["action"] = torch.tensor([1.0, 0.0, -1.0])
        td = e.step(td)["next"]
    moved = e.scene.object_positions()[0, 0] - x0
    tip_moved = td["ee_pos"][0].item() - tip[0]
    assert 0.10 < moved < tip_moved + 0.03, (moved, tip_moved)
    assert not td["off_table"].item()
    e.close()


@pytest.mark.parametrize("num_objects,expected", [(1, 0.9), (2, 0.5)])
def test_scripted_pusher_solves_the_task_within_the_horizon(num_objects, expected):
    """The task is solvable from the state at the ECRL horizon; RL success is judged against this."""
    from torchrl.envs import StepCounter, TransformedEnv

    from blockrl.envs.scripted import ScriptedPusher

    env = TransformedEnv(make(render=False, num_objects=num_objects, seed=3),
                         StepCounter(horizon_for(num_objects)))
    n, wins = 12, 0
    for _ in range(n):
        td = env.rollout(1000, ScriptedPusher())
        wins += int(td["next", "is_success"][-1].item())
        assert td.shape[0] <= horizon_for(num_objects)
    assert wins / n >= expected
    env.close()


def test_moving_objects_leaves_the_other_goals_at_their_start():
    env = FrankaPushEnv(num_objects=3, render=False, moving_objects=1, seed=3)
    moved = []
    for _ in range(12):
        td = env.reset()
        start, goal = td["achieved_goal"], td["desired_goal"]
        stays = (goal - start).norm(dim=-1) < 1e-4
        assert int(stays.sum()) == 2  # exactly one object has a goal elsewhere
        moved.append(int((~stays).nonzero()))
        apart = (goal[:, None] - goal[None]).norm(dim=-1) + torch.eye(3)
        assert (apart >= env.min_spacing - 1e-6).all()  # the moving goal keeps clear of the objects that stay
    assert len(set(moved)) > 1  # which object moves is drawn per episode
    full = FrankaPushEnv(num_objects=2, render=False, moving_objects=2, seed=3).reset()
    assert ((full["desired_goal"] - full["achieved_goal"]).norm(dim=-1) > 1e-4).all()
    with pytest.raises(ValueError, match="moving_objects must be in 1..num_objects=2"):
        FrankaPushEnv(num_objects=2, render=False, moving_objects=3)


def test_moving_order_first_always_moves_the_first_objects():
    env = FrankaPushEnv(num_objects=3, render=False, moving_objects=2, moving_order="first", seed=5)
    for _ in range(8):
        td = env.reset()
        moves = (td["desired_goal"] - td["achieved_goal"]).norm(dim=-1) > 1e-4
        assert moves.tolist() == [True, True, False]
    with pytest.raises(ValueError, match=r"moving_order='last'.*\['random', 'first'\]"):
        FrankaPushEnv(num_objects=2, render=False, moving_objects=1, moving_order="last")

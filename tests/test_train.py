"""blockrl-train pieces: the TD3 loss changes (action penalty, target clamp), exploration, ECRL's decay, a short
run on the fake push env (checkpoint, metrics), exact resume, and the stop on a non-finite loss."""
import copy
import json
import os

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from blockrl.encoders.state import StateEncoder
from blockrl.cli.train import train
from blockrl.utils.io import load_checkpoint
from blockrl.rl.checkpoint import resume_run, warm_start
from blockrl.rl.demonstrations import add_demonstrations
from blockrl.rl.envs import env_horizon, env_success_radius, per_objects
from blockrl.rl.hooks import EvalHook
from blockrl.rl.exploration import ExplorationPolicy, linear_decay
from blockrl.rl.loss import ForeachSoftUpdate, TD3HERLoss
from blockrl.rl.run import make_run
from torchrl.objectives import SoftUpdate, ValueEstimators

torch.set_num_threads(1)

RL = dict(num_envs=2, batch_size=16, buffer_size=2000, warmup_episodes=2, eval_every=24, eval_episodes=2,
          eval_envs=2, checkpoint_every=24, parallel=False, eval_horizon=None, lr=5e-4, gamma=0.98,
          tau=0.05, action_noise=0.2, epsilon=0.3,
          decay=dict(final_fraction=0.5, epoch_episodes=1, start_epochs=2, end_epochs=6),
          her_ratio=0.3, her_goal_source=None, utd_ratio=0.5, policy_delay=2, target_noise=0.2,
          target_noise_clip=0.5, action_l2=1.0, target_value_range=[-100.0, 0.0], loss_function="l2",
          views=None,
          # what these tests were written against (the config's scale defaults differ)
          normalize_slots=False, moved_fraction=0.0, reward_scale=1.0)
POLICY = {"_target_": "blockrl.policies.EITPolicy", "embed_dim": 16, "num_heads": 2, "mlp_hidden": 16,
          "head_layers": 1}


_DEFAULT_RL = None


def default_rl() -> dict:
    """The ``rl`` section of ``conf/train.yaml`` (scale=tiny), composed once: the defaults every test run starts from."""
    global _DEFAULT_RL
    if _DEFAULT_RL is None:
        from pathlib import Path

        from hydra import compose, initialize_config_dir
        from omegaconf import OmegaConf

        import blockrl

        conf = str(Path(blockrl.__file__).parent / "conf")
        with initialize_config_dir(config_dir=conf, version_base="1.3"):
            cfg = compose("train", overrides=["scale=tiny", "out=unused", "encoder=state"])
        _DEFAULT_RL = OmegaConf.to_container(cfg.rl, resolve=True)
    return copy.deepcopy(_DEFAULT_RL)


def make_cfg(frames=48, **rl):
    return {"seed": 0, "threads": 1, "device": "cpu", "frames": frames,
            "rl": {**default_rl(), **copy.deepcopy(RL), **rl},
            "env": {"_target_": "test_transform.FakePushEnv", "num_objects": 1, "horizon": 6, "success_radius": 0.04},
            "encoder": {"_target_": "blockrl.encoders.state.StateEncoder", "num_objects": 1},
            "policy": dict(POLICY)}


class Actor(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(2, 3)

    def forward(self, slots, goal_slots):
        return torch.tanh(self.lin(torch.stack([slots.mean((-1, -2)), goal_slots.mean((-1, -2))], -1)))


class Critic(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(5, 1)

    def forward(self, slots, goal_slots, action):
        return self.lin(torch.cat([slots.mean((-1, -2))[..., None], goal_slots.mean((-1, -2))[..., None], action], -1))


def _loss(**kw):
    actor = TensorDictModule(Actor(), ["slots", "goal_slots"], ["action"])
    critic = TensorDictModule(Critic(), ["slots", "goal_slots", "action"], ["state_action_value"])
    loss = TD3HERLoss(actor, critic, bounds=(-1.0, 1.0), action_l2=1.0, deactivate_vmap=True, **kw)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.98)
    return loss, actor


def _batch(b=8, reward=-0.1):
    s = torch.randn(b, 3, 4)
    return TensorDict({"slots": s, "goal_slots": s.flip(0), "action": torch.rand(b, 3) * 2 - 1,
                       "next": {"slots": s + 0.1, "goal_slots": s.flip(0), "reward": torch.full((b, 1), reward),
                                "done": torch.zeros(b, 1, dtype=torch.bool),
                                "terminated": torch.zeros(b, 1, dtype=torch.bool)}}, [b])


def test_actor_loss_adds_the_action_penalty():
    loss, actor = _loss()
    td = _batch()
    val, meta = loss.actor_loss(td)
    a = actor(td.clone())["action"]
    q = loss.qvalue_network_params[0]
    with q.to_module(loss.qvalue_network):
        qv = loss.qvalue_network(td.clone().set("action", a))["state_action_value"].squeeze(-1)
    torch.testing.assert_close(val, (-qv + a.pow(2).mean(-1)).mean())
    val.backward()
    assert actor.module.lin.weight.grad is not None


def test_foreach_soft_update_matches_torchrl_s_soft_update():
    fast_loss, _ = _loss()
    with torch.no_grad():
        for p in fast_loss.actor_network_params.values(True, True):
            p.normal_()
        for p in fast_loss.qvalue_network_params.values(True, True):
            p.normal_()
    ref_loss = copy.deepcopy(fast_loss)
    fast, ref = ForeachSoftUpdate(fast_loss, tau=0.05), SoftUpdate(ref_loss, tau=0.05)
    with torch.no_grad():  # move the sources away from the targets that init_ copied
        for loss in (fast_loss, ref_loss):
            for p in loss.qvalue_network_params.values(True, True):
                p.add_(1.0)
    for _ in range(3):
        fast.step()
        ref.step()
    for name in ("target_actor_network_params", "target_qvalue_network_params"):
        got = getattr(fast_loss, name).flatten_keys()
        want = getattr(ref_loss, name).flatten_keys()
        assert set(got.keys()) == set(want.keys())
        for key in want.keys():
            torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)
    moved = fast_loss.target_qvalue_network_params.flatten_keys()
    start = fast_loss.qvalue_network_params.flatten_keys()
    assert any(not torch.equal(moved[k], start[k] - 1.0) for k in start.keys())  # the targets did move


def test_target_values_are_clamped_to_the_return_range():
    loss, _ = _loss(target_value_range=(-100.0, 0.0))
    _, meta = loss.value_loss(_batch(reward=-1e4))
    assert (meta["target_value"] >= -100.0).all()
    _, meta = loss.value_loss(_batch(reward=+50.0))
    assert (meta["target_value"] <= 0.0).all()
    free, _ = _loss(target_value_range=None)
    _, meta = free.value_loss(_batch(reward=-1e4))
    assert (meta["target_value"] < -1000).all()


def test_exploration_policy_noise_epsilon_and_warmup():
    actor = TensorDictModule(Actor(), ["slots", "goal_slots"], ["action"])
    td = _batch(256).select("slots", "goal_slots")
    greedy = actor(td.clone())["action"]
    pol = ExplorationPolicy(actor, sigma=0.0, epsilon=0.0)
    torch.testing.assert_close(pol(td.clone())["action"], greedy)
    pol.sigma = 0.2
    noisy = pol(td.clone())["action"]
    assert 0.1 < (noisy - greedy).std() < 0.3 and noisy.abs().max() <= 1
    pol.sigma, pol.epsilon = 0.0, 1.0
    uni = pol(td.clone())["action"]
    assert not torch.allclose(uni, greedy) and uni.abs().max() <= 1 and uni.std() > 0.4
    pol.epsilon, pol.random = 0.0, True
    assert not torch.allclose(pol(td.clone())["action"], greedy)


def test_ecrl_decay_schedule_and_per_object_settings():
    assert linear_decay(0.3, 5, 10, 20, 0.5) == 0.3
    assert linear_decay(0.3, 15, 10, 20, 0.5) == pytest.approx(0.225)
    assert linear_decay(0.3, 25, 10, 20, 0.5) == pytest.approx(0.15)
    assert per_objects([1, 2, 3], 2, "x") == 2 and per_objects(7, 3, "x") == 7
    with pytest.raises(ValueError, match="no entry for 4 objects"):
        per_objects([1, 2, 3], 4, "frames")
    assert env_horizon({"num_objects": 2, "horizon": None}) == 50 and env_horizon({"num_objects": 2, "horizon": 9}) == 9
    assert env_horizon({"num_objects": 4}) == 150  # the env's rule beyond ECRL's table; the trainer follows it
    assert env_success_radius({}) == 0.04 and env_success_radius({"success_radius": 0.05}) == 0.05


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    tr = make_run(make_cfg(frames=48), out)
    return tr, train(tr, progress=False), out


def test_short_run_writes_checkpoint_metrics_and_learns_on_her_batches(full_run):
    tr, m, tmp_path = full_run
    assert m["status"] == "done" and m["frames"] == 48 and m["episodes"] == 8
    # the first iteration's 2 episodes are the random warm-up; updates follow every iteration, 0.5 per transition
    assert m["updates"] == 4 * 6
    assert tr.explore.random is False
    assert set(m["final_eval"]) >= {"success_rate", "success_fraction", "avg_return", "max_obj_dist", "avg_obj_dist"}
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["frames"] == 48 and written["machine"]["cpu_count"] == os.cpu_count()
    assert (tmp_path / "checkpoint.pt").exists() and len(list(tmp_path.glob("replay-*.pt"))) == 1
    assert len(tr.buffer) == 48 and tr.buffer.num_episodes == 8
    assert tr.explore.epsilon == pytest.approx(0.15) and tr.explore.sigma == pytest.approx(0.1)  # decayed by 8 eps


def test_init_from_starts_a_two_object_run_from_a_one_object_run(full_run, tmp_path):
    """init_from: the networks and normaliser of another run (any object count for EIT), then fresh training."""
    src, _, src_out = full_run
    cfg = make_cfg(frames=24, normalize_slots=False)
    cfg["env"]["num_objects"] = cfg["encoder"]["num_objects"] = 2
    cfg["init_from"] = str(src_out)
    tr = make_run(cfg, tmp_path / "two")
    warm_start(tr, src_out / "checkpoint.pt", tr.cfg.get("init_normalizer") or "all")
    for k, v in src.loss.state_dict().items():
        torch.testing.assert_close(tr.loss.state_dict()[k], v)
    assert tr.layout.objects == (2, 3) and tr.state["frames"] == 0
    m = train(tr, progress=False)
    assert m["status"] == "done" and m["frames"] == 24
    with pytest.raises(FileNotFoundError, match="init_from=.*no blockrl-train checkpoint"):
        warm_start(make_run(cfg, tmp_path / "missing"), tmp_path / "nowhere")
    wide = make_cfg(normalize_slots=False)
    wide["policy"] = {**POLICY, "embed_dim": 32}
    with pytest.raises(ValueError, match="networks do not fit"):
        warm_start(make_run(wide, tmp_path / "wide"), src_out)
    mlp = make_cfg(normalize_slots=False)
    mlp["policy"] = {"_target_": "blockrl.policies.MLPPolicy", "mlp_hidden": 16, "num_layers": 1}
    with pytest.raises(ValueError, match="trained with policy blockrl.policies.EITPolicy"):
        warm_start(make_run(mlp, tmp_path / "mlp"), src_out)
    with pytest.raises(ValueError, match="normalize_slots"):
        warm_start(make_run(make_cfg(normalize_slots=True), tmp_path / "norm"), src_out)


@pytest.fixture(scope="module")
def normalized_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("normalized")
    tr = make_run(make_cfg(frames=24, normalize_slots=True), out)
    train(tr, progress=False)
    return tr, out


@pytest.mark.parametrize("mode", ["varied", "all", "none"])
def test_init_from_carries_the_normaliser_statistics_init_normalizer_names(normalized_run, tmp_path, mode):
    """varied: the features constant in the source (zero padding, the tag blocks it never filled) restart."""
    src, src_out = normalized_run
    cfg = make_cfg(frames=24, normalize_slots=True)
    cfg["env"]["num_objects"] = cfg["encoder"]["num_objects"] = 2
    cfg["init_normalizer"] = mode
    tr = make_run(cfg, tmp_path / mode)
    warm_start(tr, src_out, tr.cfg.get("init_normalizer") or "all")
    constant = src.normalizer.constant_features()
    assert 0 < int(constant.sum()) < len(constant)  # positions varied, padding did not
    expect = {"varied": torch.where(constant, 0.0, src.normalizer.count), "all": src.normalizer.count,
              "none": torch.zeros_like(src.normalizer.count)}[mode]
    torch.testing.assert_close(tr.normalizer.count, expect)
    with pytest.raises(ValueError, match="init_normalizer='some'; allowed values"):
        warm_start(make_run(cfg, tmp_path / "bad"), src_out, "some")


def test_init_from_a_flat_critic_starts_a_per_object_critic_as_its_term(full_run, tmp_path):
    """A 1-object run's critic is the per-object critic's term (the same network on a one-object scene)."""
    src, _, src_out = full_run
    cfg = make_cfg(frames=24)
    cfg["env"]["num_objects"] = cfg["encoder"]["num_objects"] = 2
    cfg["policy"] = {**POLICY, "critic_form": "per_object"}
    tr = make_run(cfg, tmp_path / "per_object")
    warm_start(tr, src_out, tr.cfg.get("init_normalizer") or "all")
    theirs, mine = src.loss.state_dict(), tr.loss.state_dict()
    term = [k for k in mine if ".module.term." in k]
    assert term and all(k.startswith(("qvalue", "target_qvalue")) for k in term)
    for k, v in mine.items():
        torch.testing.assert_close(v, theirs[k.replace(".module.term.", ".module.")])
    assert train(tr, progress=False)["frames"] == 24


def test_resume_is_exact(full_run, tmp_path):
    """Also after other runs were dropped: their envs' close (at garbage collection) raises torch's thread
    count, which changes float reductions; a run uses its configured ``threads``."""
    full = full_run[0]
    torch.set_num_threads(2)
    part = make_run(make_cfg(frames=24), tmp_path / "part")
    train(part, progress=False)
    resumed = make_run(make_cfg(frames=48), tmp_path / "part")
    train(resumed, resume=True, progress=False)
    a, b = full.loss.state_dict(), resumed.loss.state_dict()
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=f"{k} differs after resume")
    assert full.state["updates"] == resumed.state["updates"]
    assert (full.buffer.sample(8) == resumed.buffer.sample(8)).all()


def test_resume_with_another_learning_rate_uses_it(full_run, tmp_path):
    """The optimisers' saved state holds the run's old rl.lr; resuming with a new one must not keep the old."""
    _, _, out = full_run
    resumed = make_run(make_cfg(frames=60, lr=1e-4), out)
    assert resume_run(resumed)
    lrs = [g["lr"] for o in (resumed.updater.actor_optim, resumed.updater.critic_optim) for g in o.param_groups]
    assert lrs and all(lr == 1e-4 for lr in lrs)
    assert resumed.updater.critic_optim.state  # the Adam moments were still restored


def test_resume_with_other_networks_fails_clearly_and_keeps_the_checkpoint(full_run, tmp_path):
    """TD3Loss.load_state_dict accepts a state of other networks without a word (its parameter TensorDicts report
    no missing or unexpected keys), which would resume with fresh networks; the trainer refuses instead."""
    _, _, out = full_run
    before = (out / "checkpoint.pt").read_bytes()
    cfg = make_cfg(frames=60)
    cfg["policy"] = {**POLICY, "critic_form": "per_object"}
    with pytest.raises(ValueError, match="resume from .*checkpoint.pt: its networks do not fit this run's"):
        resume_run(make_run(cfg, out))
    assert (out / "checkpoint.pt").read_bytes() == before


def _lrs(tr):
    return [g["lr"] for o in (tr.updater.actor_optim, tr.updater.critic_optim) for g in o.param_groups]


def test_best_checkpoint_holds_the_networks_at_the_best_evaluation(tmp_path, monkeypatch):
    """best.pt is rewritten only when an evaluation beats every earlier one, and blockrl-eval and init_from read it."""
    from blockrl.cli.eval import load_run

    tr = make_run(make_cfg(frames=96), tmp_path)
    successes, actors = iter([0.25, 0.5, 0.5, 0.25]), []  # evaluations at frames 24, 48, 72, 96

    def fake_evaluate(hook, run):
        actors.append({k: v.clone() for k, v in run.actor.state_dict().items()})
        return {"success_rate": next(successes)}

    monkeypatch.setattr(EvalHook, "evaluate", fake_evaluate)
    train(tr, progress=False)
    best = load_checkpoint(tmp_path / "best.pt")
    assert best["state"]["frames"] == 48 and best["state"]["best_success"] == 0.5  # the tie at 72 does not rewrite
    assert not {"actor_optim", "critic_optim", "rng", "replay_file"} & set(best)
    _, _, actor, _ = load_run(tmp_path / "best.pt")
    for k, v in actor.state_dict().items():
        assert torch.equal(v, actors[1][k])
    assert any(not torch.equal(v, actors[1][k]) for k, v in tr.actor.state_dict().items())  # trained on after it
    warm = make_run(make_cfg(frames=24), tmp_path / "warm")
    warm_start(warm, str(tmp_path / "best.pt"))
    assert all(torch.equal(v, actors[1][k]) for k, v in warm.actor.state_dict().items())


def test_lr_drop_lowers_the_rate_at_the_first_evaluation_that_reaches_it_and_a_resume_keeps_it(tmp_path):
    drop = {"at_success": 0.0, "lr": 2e-5}  # every evaluation reaches 0.0: the first one (frame 24) drops
    tr = make_run(make_cfg(frames=48, lr_drop=drop), tmp_path)
    assert _lrs(tr) == [5e-4, 5e-4]
    train(tr, progress=False)
    assert tr.state["lr_dropped_at"] == 24 and _lrs(tr) == [2e-5, 2e-5]
    resumed = make_run(make_cfg(frames=72, lr_drop=drop), tmp_path)
    assert resume_run(resumed) and resumed.state["lr_dropped_at"] == 24 and _lrs(resumed) == [2e-5, 2e-5]


def test_lr_drop_off_or_not_reached_keeps_rl_lr(tmp_path):
    tr = make_run(make_cfg(frames=48, lr_drop={"at_success": 1.0, "lr": 2e-5}), tmp_path)
    tr.lr_drop.maybe_drop(tr.state, tr.updater, 0.99)
    assert tr.state["lr_dropped_at"] is None and _lrs(tr) == [5e-4, 5e-4]
    tr.lr_drop.maybe_drop(tr.state, tr.updater, 1.0)
    assert tr.state["lr_dropped_at"] == 0 and _lrs(tr) == [2e-5, 2e-5]
    off = make_run(make_cfg(frames=48, lr_drop={"at_success": None, "lr": 2e-5}), tmp_path / "off")
    off.lr_drop.maybe_drop(off.state, off.updater, 1.0)
    assert off.state["lr_dropped_at"] is None and _lrs(off) == [5e-4, 5e-4]


def test_resuming_with_lr_drop_a_run_that_already_reached_it_drops_at_once(full_run, tmp_path):
    tr, _, out = full_run
    assert tr.state["best_success"] >= 0.0 and tr.state["lr_dropped_at"] is None
    resumed = make_run(make_cfg(frames=60, lr_drop={"at_success": 0.0, "lr": 3e-5}), out)
    assert resume_run(resumed) and resumed.state["lr_dropped_at"] == 48 and _lrs(resumed) == [3e-5, 3e-5]


@pytest.mark.parametrize("drop, match", [({"at_success": 1.5}, "at_success"),
                                         ({"at_success": 0.9, "lr": 0.0}, "lr_drop.lr")])
def test_bad_lr_drop_is_a_clear_error(tmp_path, drop, match):
    with pytest.raises(ValueError, match=match):
        make_run(make_cfg(lr_drop=drop), tmp_path)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    tr = make_run(make_cfg(frames=24), tmp_path)
    train(tr, progress=False)
    good = load_checkpoint(tmp_path / "checkpoint.pt")
    tr2 = make_run(make_cfg(frames=48), tmp_path)
    resume_run(tr2)
    with torch.no_grad():
        p = [v for v in tr2.loss.qvalue_network_params.values(True, True) if v.is_floating_point()][0]
        p.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="last good checkpoint"):
        train(tr2, resume=False, progress=False)
    kept = load_checkpoint(tmp_path / "checkpoint.pt")
    assert kept["state"]["frames"] == good["state"]["frames"] == 24
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "non-finite loss"


def test_image_encoder_without_checkpoint_is_a_clear_error(tmp_path):
    cfg = make_cfg()
    cfg["encoder"] = {"_target_": "blockrl.encoders.scene_model.SceneModel"}
    with pytest.raises(ValueError, match="encoder.checkpoint"):
        make_run(cfg, tmp_path)


def test_cli_config_runs_on_the_real_state_env(tmp_path):
    from hydra import compose, initialize_config_dir

    import blockrl.cli.train as train_mod

    conf = str(__import__("pathlib").Path(train_mod.__file__).parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("train", overrides=["encoder=state", "policy=bt", "env.num_objects=1", "scale=tiny",
                                          f"out={tmp_path}", "frames=60", "wandb=false", "progress=false",
                                          "rl.eval_episodes=2"])
    m = train_mod._main(cfg)
    assert m["status"] == "done" and m["frames"] == 60 and m["horizon"] == 30 and m["policy"] == "bt"
    assert (tmp_path / "train.csv").exists() and (tmp_path / "checkpoint.pt").exists()
    last = list(__import__("csv").DictReader(open(tmp_path / "train.csv")))[-1]
    assert 0.0 <= float(last["eval/moved_objects"]) <= 1.0 and 0.0 <= float(last["eval/closer_objects"]) <= 1.0
    ckpt = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ckpt["config"]["rl"]["batch_size"] == 32 and ckpt["layout"]["num_blocks"] == 4


@pytest.mark.parametrize("name,encoder,policy,k", [
    ("state_eit", "StateEncoder", "EITPolicy", 1), ("state_bt", "StateEncoder", "BTPolicy", 1),
    ("ours_bt", "build_scene_model", "BTPolicy", 2), ("ours_eit", "build_scene_model", "EITPolicy", 2),
    ("osrt_eit", "build_scene_model", "EITPolicy", 2), ("setlatent_mlp", "build_scene_model", "MLPPolicy", 2)])
def test_experiment_presets_compose(name, encoder, policy, k):
    from hydra import compose, initialize_config_dir

    import blockrl.cli.train as train_mod

    conf = str(__import__("pathlib").Path(train_mod.__file__).parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={name}", "out=/tmp/unused", "scale=paper"])
    assert cfg.encoder._target_.endswith(encoder) and cfg.policy._target_.endswith(policy)
    assert cfg.env.num_objects == k and cfg.rl.batch_size == 512 and cfg.rl.num_envs == 16  # Table 6
    assert cfg.rl.lr == 5e-4 and cfg.rl.gamma == 0.98 and cfg.rl.tau == 0.05 and cfg.rl.her_ratio == 0.3


def test_evaluate_scores_each_env_s_first_episode():
    from blockrl.metrics.rl import episode_metrics, object_progress
    from blockrl.rl.evaluation import evaluate
    from torchrl.envs import SerialEnv, TransformedEnv

    from blockrl.encoders.transform import EncoderTransform
    from test_transform import make_env

    enc = StateEncoder(1)
    env = TransformedEnv(SerialEnv(2, [lambda: make_env(render=False, T=3), lambda: make_env(render=False, T=5)]),
                         EncoderTransform(enc))
    actor = TensorDictModule(Actor(), ["slots", "goal_slots"], ["action"])
    m, td = evaluate(env, actor, episodes=2, horizon=5, radius=0.04, seed=0)
    nxt = td["next"]
    final = torch.stack([nxt["achieved_goal"][0, 2], nxt["achieved_goal"][1, 4]])
    desired = torch.stack([nxt["desired_goal"][0, 2], nxt["desired_goal"][1, 4]])
    ref = episode_metrics(final, desired, [nxt["reward"][0, :3, 0], nxt["reward"][1, :5, 0]], 0.04)
    assert m == pytest.approx(ref)
    mp, _ = evaluate(env, actor, episodes=2, horizon=5, radius=0.04, seed=0, progress=True)  # the same seeded rollout
    assert mp == pytest.approx({**ref, **object_progress(td["achieved_goal"][:, 0], final, desired)})


class ReachEnv(__import__("test_transform").FakePushEnv):
    """The fake push env with its object glued to the end effector: a reach task TD3 + HER must solve quickly."""

    def _glue(self, out):
        self.obj = self.ee[:2].clone().unsqueeze(0).repeat(self.K, 1)
        o = self._obs()
        if "reward" in out.keys():
            o["reward"] = -torch.linalg.vector_norm(self.obj - self.goal, dim=-1).mean().reshape(1)
        o.update({k: torch.zeros(1, dtype=torch.bool) for k in ("done", "terminated", "truncated")})
        return o

    def _reset(self, td):
        return self._glue(super()._reset(td))

    def _step(self, td):
        self.ee = self.ee.clamp(-0.3, 0.3)
        return self._glue(super()._step(td))


@pytest.mark.slow
def test_td3_her_learns_a_reach_task(tmp_path):
    """End-to-end learning check (about 3 min on a loaded 2-core CPU): eval success rises from ~0.2 to >= 0.6."""
    cfg = make_cfg(frames=2400, num_envs=4, horizon=10, batch_size=128, eval_every=800, eval_episodes=16,
                   eval_envs=4, checkpoint_every=0, warmup_episodes=8,
                   decay=dict(final_fraction=0.5, epoch_episodes=20, start_epochs=10, end_epochs=20))
    cfg["env"]["_target_"] = "test_train.ReachEnv"
    cfg["policy"] = {"_target_": "blockrl.policies.EITPolicy", "embed_dim": 32, "num_heads": 4, "mlp_hidden": 64,
                     "head_layers": 2}
    m = train(make_run(cfg, tmp_path), progress=False)
    assert m["final_eval"]["success_rate"] >= 0.6, m


def test_demonstrations_fill_their_buffer_and_a_share_of_every_batch(tmp_path):
    cfg = make_cfg(frames=120, horizon=30, demo_episodes=2, demo_noise=0.0, demo_fraction=0.25, bc_weight=1.0,
                   warmup_episodes=0)
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 1, "render": False}
    tr = make_run(cfg, tmp_path)
    add_demonstrations(tr, 2)
    assert tr.demo_buffer.num_episodes == 2 and len(tr.buffer) == 0
    assert tr.state["frames"] == 60 and tr.state["episodes"] == 2
    eps = tr.demo_buffer.storage[:2]
    moved = (eps["next", "achieved_goal"][:, -1] - eps["achieved_goal"][:, 0]).norm(dim=-1)
    start = (eps["achieved_goal"][:, 0] - eps["desired_goal"][:, 0]).norm(dim=-1)
    end = (eps["next", "achieved_goal"][:, -1] - eps["desired_goal"][:, -1]).norm(dim=-1)
    assert (moved > 0.02).all() and (end < start).all()  # the scripted pusher pushes towards the goal
    m = train(tr, progress=False)  # one more iteration of 2 own episodes, then updates on mixed batches
    assert m["frames"] == 120 and m["status"] == "done" and m["updates"] == 30
    batch = tr.sampler.raw()
    assert batch.shape == (16,) and int(batch["demo"].sum()) == 4
    loss, info = tr.loss.actor_loss(batch)
    assert torch.isfinite(loss) and 0.0 <= float(info["bc_kept"]) <= 1.0 and float(info["bc_loss"]) >= 0.0
    resumed = make_run(cfg, tmp_path)
    assert resume_run(resumed) and resumed.demo_buffer.num_episodes == 2  # the demonstrations are checkpointed


def test_independent_her_relabels_two_objects_apart_and_rebuilds_their_goal_slots(tmp_path):
    cfg = make_cfg(frames=24, her_ratio=0.5, her_objects="independent", batch_size=512)
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 2, "render": False}
    cfg["encoder"]["num_objects"] = 2
    tr = make_run(cfg, tmp_path)
    tr.buffer.extend(tr.env.rollout(tr.task.horizon, break_when_any_done=False))
    batch = tr.sampler.raw()
    steps = batch["object_goal_step"]
    assert steps.shape == (512, 2) and (steps[:, 0] != steps[:, 1]).any()
    goal = tr.encoder.encode_goal(batch["desired_goal"], batch["object_factors"], batch["object_pos"])
    her = batch["her"]
    assert her.any() and torch.allclose(batch["goal_slots"][her], goal[her])  # rebuilt from the mixed goals
    with pytest.raises(ValueError, match="her_objects='independent' needs goal_source='encoder'"):
        make_run({**cfg, "rl": {**cfg["rl"], "her_goal_source": "future_slots"}}, tmp_path / "img")


def test_distractor_probe_settings_reach_the_env_encoder_and_replay(tmp_path):
    """env.moving_order=first, encoder.visible_objects=1, rl.reward_objects=1: object 2 stays, is hidden from the
    slots and left out of the training reward."""
    cfg = make_cfg(frames=24, her_ratio=0.5, reward_objects=1, batch_size=256)
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 2, "render": False,
                  "moving_objects": 1, "moving_order": "first"}
    cfg["encoder"].update(num_objects=2, visible_objects=1)
    tr = make_run(cfg, tmp_path)
    tr.buffer.extend(tr.env.rollout(tr.task.horizon, break_when_any_done=False))
    batch = tr.sampler.raw()
    real = ~batch["her"]
    off_goal = (batch["desired_goal"][real] - batch["achieved_goal"][real]).norm(dim=-1)  # [R, 2], real goals
    assert (off_goal[:, 1] < 0.03).float().mean() > 0.9 and off_goal[:, 0].mean() > 0.05  # object 1 is the one to move
    for key in ("slots", "goal_slots"):
        assert torch.equal(batch[key][:, 3], torch.zeros_like(batch[key][:, 3]))  # object 2's slot
        assert batch[key][:, 2].abs().sum() > 0
    dist = (batch["desired_goal"][:, 0] - batch["next", "achieved_goal"][:, 0]).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(batch["next", "reward"], -tr.buffer.reward_scale * dist)
    with pytest.raises(ValueError, match="rl.reward_objects=3 but env.num_objects=2"):
        make_run({**cfg, "rl": {**cfg["rl"], "reward_objects": 3}}, tmp_path / "too_many")
    with pytest.raises(ValueError, match="rl.her_relabel_objects=3 but env.num_objects=2"):
        make_run({**cfg, "rl": {**cfg["rl"], "her_relabel_objects": 3}}, tmp_path / "too_many_relabelled")
    assert make_run({**cfg, "rl": {**cfg["rl"], "her_relabel_objects": 1}}, tmp_path / "first").buffer.relabel_objects == 1


def test_bc_term_clones_demonstrations_only_where_the_critic_prefers_them():
    loss, actor = _loss(bc_weight=1.0)
    b = _batch(8)
    b["demo"] = torch.tensor([True] * 4 + [False] * 4)
    base = _loss(bc_weight=0.0)[0]
    base.load_state_dict(loss.state_dict())
    with_bc, info = loss.actor_loss(b)
    without, _ = base.actor_loss(b)
    bc, kept = loss._bc_loss(b, actor(b.select("slots", "goal_slots").clone())["action"],
                             torch.full((8,), -1e9), b["demo"])  # every demo row "better": all kept
    assert kept.item() == 1.0 and bc.item() > 0
    bc_none, kept_none = loss._bc_loss(b, b["action"], torch.full((8,), 1e9), b["demo"])  # none better
    assert kept_none.item() == 0.0 and bc_none.item() == 0.0
    torch.testing.assert_close(with_bc - without, info["bc_loss"])
    unfiltered = _loss(bc_weight=1.0, bc_q_filter=False)[0]
    bc_all, kept_all = unfiltered._bc_loss(b, b["action"] + 0.5, torch.full((8,), 1e9), b["demo"])
    assert kept_all.item() == 1.0 and bc_all.item() == pytest.approx(0.75)  # 3 dims x 0.5^2, demo rows only


@pytest.mark.slow
def test_default_mlp_learns_one_object_push(tmp_path):
    """The real push task with the scale=small defaults (encoder=state policy=mlp, 1 object): within 50,000 frames
    the deterministic actor pushes the object towards its goal. Measured with seed 0 on a 2-core machine: eval
    success 0.81 and final object distance 0.032 m at 50k frames with the tip starting at 2 cm (0.78 and 0.046 m
    at the former 3.5 cm; 0.031 and 0.20 m before learning; about 16 minutes on one shared core). The bound leaves
    room for other CPUs' floating point and seeds; a run that does not learn stays at 0.031 and 0.2 m."""
    from hydra import compose, initialize_config_dir

    import blockrl.cli.train as train_mod

    conf = str(__import__("pathlib").Path(train_mod.__file__).parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("train", overrides=["encoder=state", "policy=mlp", "env.num_objects=1", "scale=small",
                                          f"out={tmp_path}", "frames=50000", "wandb=false", "progress=false",
                                          "rl.checkpoint_every=0", "seed=0", "threads=1"])
    m = train_mod._main(cfg)
    assert m["frames"] >= 50000
    assert m["final_eval"]["success_rate"] >= 0.25 and m["final_eval"]["avg_obj_dist"] < 0.12, m


def _updates(tr, n=4):
    """``n`` TD3 steps on the run's own random-action replay; the losses and the critic's weights after them."""
    torch.manual_seed(1)
    tr.buffer.extend(tr.env.rollout(tr.task.horizon, break_when_any_done=False))
    tr.buffer.assembler.reset()
    losses = [tr.updater.step()["loss_qvalue"].item() for _ in range(n)]
    return losses, torch.cat([p.detach().flatten() for p in tr.loss.qvalue_network_params.values(True, True)])


@pytest.mark.slow  # compiling takes 1-3 minutes on a cold inductor cache
def test_compiled_networks_train_as_the_eager_ones(tmp_path):
    """``rl.compile=true`` changes how the networks run, not what they compute: the same seed gives the same
    losses and weights (to float32 rounding) and the checkpointed state has the eager keys."""
    eager = make_run(make_cfg(), tmp_path / "eager")
    compiled = make_run(make_cfg(compile=True), tmp_path / "compiled")
    assert compiled.actor.module._compiled_call_impl is not None
    (l_e, w_e), (l_c, w_c) = _updates(eager), _updates(compiled)
    assert l_c == pytest.approx(l_e, rel=1e-4, abs=1e-5)
    # Adam's first steps are nearly sign steps of size lr (5e-4): float32 rounding in a tiny gradient can move a
    # weight by a fraction of that, a wrong gradient by a whole lr per step
    torch.testing.assert_close(w_c, w_e, rtol=1e-3, atol=2e-4)
    assert compiled.loss.state_dict().keys() == eager.loss.state_dict().keys()
    # the learning probes take input gradients through the compiled actor (retain_graph across action dims)
    from blockrl.rl.diagnostics import actor_critic_probe

    data = compiled.env.rollout(compiled.task.horizon, break_when_any_done=False)
    probe = actor_critic_probe(compiled.loss, data, compiled.task.action_scale, compiled.normalizer)
    assert probe["actor/sens_obj"] >= 0


def test_rl_compile_compiles_the_loss_networks_which_are_the_acting_actor(tmp_path):
    tr = make_run(make_cfg(compile=True), tmp_path)
    assert tr.loss.actor_network.module is tr.actor.module  # so the collecting policy runs compiled too
    assert tr.actor.module._compiled_call_impl is not None
    assert tr.loss.qvalue_network.module._compiled_call_impl is not None
    assert make_run(make_cfg(), tmp_path / "eager").actor.module._compiled_call_impl is None


def test_an_n_step_row_bootstraps_with_gamma_to_the_power_of_its_steps():
    """The replay's ``steps_to_next_obs`` reaches TorchRL's TD(0) estimator: target = R + gamma^m Q'(s_{t+m})."""
    loss, _ = _loss(target_value_range=None)
    batch = _batch(reward=-0.1)
    torch.manual_seed(0)
    _, one = loss.value_loss(batch.clone())
    three = batch.clone()
    three.set("steps_to_next_obs", torch.full((8, 1), 3))
    torch.manual_seed(0)
    _, meta = loss.value_loss(three)
    torch.testing.assert_close(meta["target_value"] + 0.1, 0.98 ** 2 * (one["target_value"] + 0.1))

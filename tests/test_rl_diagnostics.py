"""The RL learning instruments (moved share, actor saturation, critic probe), the slot normaliser and the device
setting of blockrl-train."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from blockrl.policies.normalizer import NormalizedActor, SlotNormalizer
from blockrl.rl.diagnostics import actor_critic_probe, input_sensitivity, moved_share
from blockrl.utils.io import resolve_device
from test_train import _loss, make_cfg

torch.set_num_threads(1)


def test_normalizer_matches_numpy_statistics_and_clips():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(40, 3, 5, generator=g) * torch.tensor([1.0, 10.0, 0.1, 0.0, 2.0]) + 3.0
    b = torch.randn(25, 3, 5, generator=g) + 3.0
    b[..., 3] = 3.0  # feature 3 is constant: it must map to 0, not blow up
    norm = SlotNormalizer(5, clip=5.0, eps=1e-2)
    norm.update(a)
    norm.update(b)
    flat = torch.cat([a, b]).reshape(-1, 5).double().numpy()
    mean, std = norm.stats()
    np.testing.assert_allclose(mean.numpy(), flat.mean(0), rtol=1e-5)
    np.testing.assert_allclose(std.numpy(), np.maximum(flat.std(0), 1e-2), rtol=1e-4)
    y = norm(torch.cat([a, b]))
    assert y.abs().max() <= 5.0 and torch.allclose(y[..., 3], torch.zeros(()), atol=1e-6)
    far = torch.full((1, 3, 5), 1e6)
    assert (norm(far) == 5.0).all()


def test_normalizer_is_identity_before_data_and_commutes_with_slot_permutation():
    norm = SlotNormalizer(4)
    x = torch.randn(6, 3, 4)
    assert torch.equal(norm(x), x.clamp(-5, 5))
    norm.update(torch.randn(50, 3, 4) * 3 + 1)
    perm = torch.tensor([2, 0, 1])
    torch.testing.assert_close(norm(x[:, perm]), norm(x)[:, perm])
    with pytest.raises(ValueError, match="feature size"):
        norm.update(torch.randn(2, 3, 5))


def test_normalizer_forget_restarts_only_the_chosen_features():
    g = torch.Generator().manual_seed(0)
    old = torch.randn(200, 3, 4, generator=g) * torch.tensor([1.0, 2.0, 0.0, 3.0])  # feature 2 never varies
    norm = SlotNormalizer(4)
    norm.update(old)
    constant = norm.constant_features()
    assert constant.tolist() == [False, False, True, False]
    norm.forget(constant)
    new = torch.randn(50, 3, 4, generator=g) + 7.0
    norm.update(new)
    mean, std = norm.stats()
    both = torch.cat([old, new]).reshape(-1, 4).double()
    np.testing.assert_allclose(mean[[0, 1, 3]].numpy(), both.mean(0)[[0, 1, 3]].numpy(), rtol=1e-5)
    np.testing.assert_allclose(mean[2].item(), new[..., 2].double().mean().item(), rtol=1e-5)  # new data only
    np.testing.assert_allclose(std[2].item(), new[..., 2].double().std(unbiased=False).item(), rtol=1e-4)
    assert SlotNormalizer(3).constant_features().all()  # nothing seen yet


def test_normalizer_loads_a_checkpoint_with_one_shared_count():
    norm = SlotNormalizer(4)
    norm.update(torch.randn(30, 3, 4) * 2 + 1)
    legacy = {k: v.clone() for k, v in norm.state_dict().items()}
    legacy["count"] = legacy["count"][0].clone()  # the 0-d count of earlier checkpoints
    loaded = SlotNormalizer(4)
    loaded.load_state_dict(legacy)
    for a, b in zip(norm.stats(), loaded.stats()):
        torch.testing.assert_close(a, b)


def test_normalized_actor_feeds_normalised_slots_and_leaves_the_tensordict_alone():
    loss, actor = _loss()
    norm = SlotNormalizer(4)
    norm.update(torch.randn(100, 3, 4) * 4 + 2)
    td = TensorDict({"slots": torch.randn(5, 3, 4), "goal_slots": torch.randn(5, 3, 4)}, [5])
    before = td.clone()
    out = NormalizedActor(actor, norm)(td)
    assert torch.equal(out["slots"], before["slots"]) and torch.equal(out["goal_slots"], before["goal_slots"])
    expected = actor(norm.normalize(before, ["slots", "goal_slots"]))["action"]
    torch.testing.assert_close(out["action"], expected)


def _episodes_batch():
    """2 envs x 4 steps, 1 object. Env 0: one episode whose object moves 3 cm. Env 1: an episode ending at step 1
    after a 1 cm move, then one that moves 2.5 cm."""
    start = torch.zeros(2, 4, 1, 2)
    after = torch.zeros(2, 4, 1, 2)
    after[0, 2:, 0, 0] = 0.03
    after[1, 0:2, 0, 1] = 0.01
    start[1, 2:, 0] = torch.tensor([0.1, 0.1])
    after[1, 2:, 0] = torch.tensor([0.1, 0.1])
    after[1, 3, 0, 0] += 0.025
    done = torch.zeros(2, 4, 1, dtype=torch.bool)
    done[:, -1] = True
    done[1, 1] = True
    return TensorDict({"achieved_goal": start, "next": {"achieved_goal": after, "done": done}}, [2, 4])


def test_moved_share_counts_episodes_cut_at_done():
    assert moved_share(_episodes_batch()) == pytest.approx(2 / 3)
    assert moved_share(_episodes_batch(), moved_m=0.028) == pytest.approx(1 / 3)


def test_actor_critic_probe_scores_scripted_against_actor_actions():
    loss, _ = _loss()
    n = 12
    s = torch.randn(n, 3, 4)
    data = TensorDict({"slots": s, "goal_slots": s.flip(0), "object_pos": torch.rand(n, 1, 3) * 0.2,
                       "desired_goal": torch.rand(n, 1, 2) * 0.2, "ee_pos": torch.rand(n, 3) * 0.2}, [n])
    out = actor_critic_probe(loss, data, action_scale=0.125)
    assert out["critic/q_gap"] == pytest.approx(out["critic/q_scripted"] - out["critic/q_actor"])
    assert 0.0 <= out["actor/saturated"] <= 1.0 and 0.0 <= out["actor/mean_abs_action"] <= 1.0
    with torch.no_grad():  # the actor's value by hand, with the first critic
        action = loss.actor_network(data.select("slots", "goal_slots").clone())["action"]
        q = loss._detached_q(data.select("slots", "goal_slots").clone().set("action", action))
    assert out["critic/q_actor"] == pytest.approx(q.mean().item(), abs=1e-6)


def test_done_object_probe_marks_each_object_done_and_scores_the_actor_against_the_pusher():
    from tensordict.nn import TensorDictModule
    from torchrl.objectives import ValueEstimators

    from blockrl.encoders.state import StateEncoder
    from blockrl.envs.scripted import ScriptedPusher
    from blockrl.rl.diagnostics import done_object_probe
    from blockrl.rl.loss import TD3HERLoss

    enc = StateEncoder(2, identity="index")
    seen = []

    class Rightwards(torch.nn.Module):  # always +x; records the goal slots it is shown
        def __init__(self):
            super().__init__()
            self.b = torch.nn.Parameter(torch.tensor([0.8, 0.0, 0.0]))

        def forward(self, slots, goal_slots):
            seen.append(goal_slots.clone())
            return self.b.expand(*slots.shape[:-2], 3)

    class Critic(torch.nn.Module):  # Q linear in the action
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.tensor([1.0, -1.0, 0.0]))

        def forward(self, slots, goal_slots, action):
            return (action * self.w).sum(-1, keepdim=True)

    actor = TensorDictModule(Rightwards(), ["slots", "goal_slots"], ["action"])
    critic = TensorDictModule(Critic(), ["slots", "goal_slots", "action"], ["state_action_value"])
    loss = TD3HERLoss(actor, critic, bounds=(-1.0, 1.0), deactivate_vmap=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.98)
    g = torch.Generator().manual_seed(0)
    n = 16
    pos = torch.cat([torch.rand(n, 2, 2, generator=g) * 0.3 - 0.15, torch.full((n, 2, 1), 0.025)], -1)
    goal, ee = torch.rand(n, 2, 2, generator=g) * 0.3 - 0.15, torch.rand(n, 3, generator=g) * 0.2
    factors = torch.zeros(n, 2, 3, dtype=torch.long)
    data = TensorDict({"slots": enc.encode_state(pos, factors, ee), "goal_slots": enc.encode_goal(goal, factors, pos),
                       "object_pos": pos, "object_factors": factors, "desired_goal": goal, "ee_pos": ee}, [n])
    out = done_object_probe(loss, data, enc, action_scale=0.125)
    for i in range(2):
        done = goal.clone()
        done[:, i] = pos[:, i, :2]
        torch.testing.assert_close(seen[i], enc.encode_goal(done, factors, pos))  # object i at its goal
        s = ScriptedPusher(action_scale=0.125)(TensorDict({"object_pos": pos, "desired_goal": done, "ee_pos": ee},
                                                          [n]))["action"]
        cos = (s[:, 0] / s[:, :2].norm(dim=-1)).mean().item()  # the actor points along +x
        assert out[f"actor/cos_scripted_done_{i + 1}"] == pytest.approx(cos, abs=1e-5)
        obs = TensorDict({"slots": data["slots"], "goal_slots": seen[i]}, [n])
        with torch.no_grad():  # the loss's first critic by hand
            q = [loss._detached_q(obs.clone().set("action", a)).mean().item() for a in (s, actor.module.b.expand(n, 3))]
        assert out[f"critic/q_gap_done_{i + 1}"] == pytest.approx(q[0] - q[1], abs=1e-5)


def test_input_sensitivity_of_a_linear_actor_matches_its_weights():
    """A hand-made actor with known weights: a_i = 2 obj0_pos + 0.5 goal_obj1_pos + 3 agent[5] for each of 3 dims."""
    from tensordict.nn import TensorDictModule

    from blockrl.encoders.layout import SlotLayout

    layout = SlotLayout(num_slots=4, slot_dim=8, background=(0,), agent=(1,), objects=(2, 3), num_blocks=2,
                        position_blocks=(1,))

    class Linear(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.layout = layout

        def forward(self, slots, goal_slots):
            a = 2.0 * slots[..., 2, 4] + 0.5 * goal_slots[..., 3, 5] + 3.0 * slots[..., 1, 5] + 7.0 * slots[..., 2, 0]
            return a.unsqueeze(-1).expand(*a.shape, 3)

    actor = TensorDictModule(Linear(), in_keys=["slots", "goal_slots"], out_keys=["action"])
    obs = TensorDict({"slots": torch.randn(6, 4, 8), "goal_slots": torch.randn(6, 4, 8)}, [6])
    out = input_sensitivity(actor, obs)
    # per object slot (2 of them), position block only (dims 4..7): slot 2's dim 0 is a static block and not counted
    assert out["actor/sens_obj"] == pytest.approx(3 * 2.0 / 2)
    assert out["actor/sens_obj_goal"] == pytest.approx(3 * 0.5 / 2)
    assert out["actor/sens_agent"] == pytest.approx(3 * 3.0)
    assert out["actor/sens_obj_1"] == pytest.approx(3 * 2.0) and out["actor/sens_obj_2"] == pytest.approx(0.0)
    assert not obs["slots"].requires_grad  # the caller's tensors are left alone


def test_train_csv_logs_the_instruments_and_a_normalised_run_resumes_exactly(tmp_path):
    from blockrl.cli.eval import load_run
    from blockrl.cli.train import train
    from blockrl.rl.checkpoint import resume_run
    from blockrl.rl.run import make_run
    from blockrl.utils.logging import RunLogger

    (tmp_path / "a").mkdir()
    logger = RunLogger(tmp_path / "a", "train", use_wandb=False)
    full = make_run(make_cfg(frames=48, normalize_slots=True), tmp_path / "a")
    train(full, progress=False, logger=logger)
    logger.close()
    header = (tmp_path / "a" / "train.csv").read_text().splitlines()[0].split(",")
    for col in ("explore/moved_share", "actor/mean_abs_action", "actor/saturated", "critic/td_error",
                "critic/q_scripted", "critic/q_actor", "critic/q_gap", "actor/sens_obj", "actor/sens_obj_goal",
                "actor/sens_agent"):
        assert col in header
    assert (full.normalizer.count > 0).all()
    train(make_run(make_cfg(frames=24, normalize_slots=True), tmp_path / "b"), progress=False)
    resumed = make_run(make_cfg(frames=48, normalize_slots=True), tmp_path / "b")
    train(resumed, resume=True, progress=False)
    for k, v in full.normalizer.state_dict().items():
        torch.testing.assert_close(resumed.normalizer.state_dict()[k], v, rtol=0, atol=0)
    for k, v in full.loss.state_dict().items():
        torch.testing.assert_close(resumed.loss.state_dict()[k], v, rtol=0, atol=0, msg=k)
    _, _, actor, _ = load_run(tmp_path / "a")  # blockrl-eval acts on normalised slots too
    assert isinstance(actor, NormalizedActor) and torch.equal(actor.normalizer.total, full.normalizer.total)
    with pytest.raises(ValueError, match="normalize_slots"):
        resume_run(make_run(make_cfg(frames=72, normalize_slots=False), tmp_path / "a"))


def test_device_setting_is_checked():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type in ("cpu", "cuda")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
    with pytest.raises(ValueError, match="not a device"):
        resolve_device("gpu0")


def test_relocate_away_keeps_clear_of_every_reference_point_inside_the_box():
    from blockrl.rl.diagnostics import relocate_away

    gen = torch.Generator().manual_seed(0)
    ref = torch.rand(64, 3, 2, generator=gen) * torch.tensor([0.3, 0.4]) - torch.tensor([0.15, 0.2])
    xy = relocate_away(ref, (-0.15, -0.2), (0.15, 0.2), 0.08, gen)
    assert xy.shape == (64, 2)
    assert ((xy[:, None] - ref).norm(dim=-1) >= 0.08).all()
    assert (xy >= torch.tensor([-0.15, -0.2])).all() and (xy <= torch.tensor([0.15, 0.2])).all()


def test_critic_nuisance_is_zero_for_a_critic_blind_to_the_object_and_not_for_one_that_reads_it():
    from torchrl.objectives import ValueEstimators

    from blockrl.encoders.state import StateEncoder
    from blockrl.policies import get_policy
    from blockrl.rl.diagnostics import critic_nuisance
    from blockrl.rl.loss import TD3HERLoss

    enc = StateEncoder(2, identity="index")
    gen = torch.Generator().manual_seed(0)
    pos = torch.rand(32, 2, 3, generator=gen) * 0.3 - 0.15
    fac = torch.zeros(32, 2, 3, dtype=torch.long)
    obs = TensorDict({"slots": enc.encode_state(pos, fac, torch.rand(32, 3, generator=gen) * 0.3 - 0.15),
                      "goal_slots": enc.encode_goal(pos[..., :2] + 0.05, fac, pos)}, [32])
    to_xy, from_xy = (lambda m: m * enc.position_scale), (lambda x: x / enc.position_scale)
    out = {}
    for critic_objects in (1, None):
        torch.manual_seed(0)
        f = get_policy("mlp", mlp_hidden=32, num_layers=2, critic_objects=critic_objects)
        loss = TD3HERLoss(f.make_actor(enc.layout), f.make_critic(enc.layout), bounds=(-1.0, 1.0), action_l2=0.0,
                          deactivate_vmap=True)
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.98)
        out[critic_objects] = critic_nuisance(loss, obs, enc.layout.objects[1], to_xy, from_xy, (-0.15, -0.2),
                                              (0.15, 0.2), clearance=0.02, relocations=4, generator=gen)
    assert out[1]["q_std_relocated"] == pytest.approx(0.0, abs=1e-6)
    assert out[1]["grad_cos_mean"] == pytest.approx(1.0, abs=1e-5)
    assert out[None]["q_std_relocated"] > 1e-3 and out[None]["grad_cos_mean"] < 1.0
    assert out[1]["q_std_actions"] > 0 and out[None]["q_std_states"] > 0


def test_a_two_object_run_logs_the_done_object_probe(tmp_path):
    import csv

    from blockrl.cli.train import train
    from blockrl.rl.run import make_run
    from blockrl.utils.logging import RunLogger

    cfg = make_cfg(frames=24)
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 2, "render": False}
    cfg["encoder"].update(num_objects=2, identity="index")
    logger = RunLogger(tmp_path, "train", use_wandb=False)
    train(make_run(cfg, tmp_path), progress=False, logger=logger)
    logger.close()
    rows = [r for r in csv.DictReader(open(tmp_path / "train.csv")) if r.get("critic/q_gap_done_1")]
    assert rows
    for i in (1, 2):
        cos = float(rows[-1][f"actor/cos_scripted_done_{i}"])
        assert -1.0 <= cos <= 1.0 and np.isfinite(float(rows[-1][f"critic/q_gap_done_{i}"]))

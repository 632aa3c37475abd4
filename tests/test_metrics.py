"""Tests of blockrl.metrics: PSNR, FG-ARI (against sklearn), slot matching, DCI (synthetic codes)."""
import math

import numpy as np
import pytest
import torch
from sklearn.metrics import adjusted_rand_score

from blockrl.metrics import (
    adjusted_rand_index,
    compute_dci,
    dci_scores,
    fg_ari,
    find_position_blocks,
    gather_slots,
    match_slots_to_objects,
    mean_ignoring_nan,
    novel_views,
    psnr,
)

torch.set_num_threads(1)


# ---------------------------------------------------------------- PSNR
def test_psnr_known_value_and_per_item():
    target = torch.zeros(2, 10, 3)
    pred = target.clone()
    pred[0] += 0.1  # mse 0.01 -> 20 dB
    pred[1] += 0.01  # mse 1e-4 -> 40 dB
    out = psnr(pred, target)
    assert out.shape == (2,)
    assert torch.allclose(out, torch.tensor([20.0, 40.0]), atol=1e-4)
    assert math.isinf(float(psnr(target, target)[0]))


def test_psnr_any_layout_and_errors():
    x = torch.rand(3, 2, 4, 5, 3)
    assert psnr(x, x.flip(0)).shape == (3,)
    with pytest.raises(ValueError, match="same shape"):
        psnr(x, x[:2])
    with pytest.raises(ValueError, match="float"):
        psnr((x * 255).to(torch.uint8), (x * 255).to(torch.uint8))


def test_novel_views():
    assert novel_views(5, [0, 2]) == [1, 3, 4]
    with pytest.raises(ValueError, match="no novel view"):
        novel_views(2, [0, 1])
    with pytest.raises(ValueError, match="distinct"):
        novel_views(3, [0, 3])


# ---------------------------------------------------------------- ARI / FG-ARI
def test_ari_matches_sklearn_random():
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        r = int(torch.randint(2, 60, (1,), generator=g))
        true = torch.randint(0, 4, (1, r), generator=g)
        pred = torch.randint(0, 5, (1, r), generator=g)
        ours = float(adjusted_rand_index(pred, true)[0])
        assert ours == pytest.approx(adjusted_rand_score(true[0].numpy(), pred[0].numpy()), abs=1e-10)


def test_fg_ari_matches_sklearn_on_foreground_per_scene():
    g = torch.Generator().manual_seed(1)
    b, r, n = 6, 200, 5
    seg = torch.randint(0, 5, (b, r), generator=g)  # 0 bg, 1 agent, 2.. objects
    weights = torch.rand(b, r, n, generator=g)
    # make a couple of scenes well segmented so values span a range
    weights[0] = torch.nn.functional.one_hot(seg[0], n).float() + 0.01 * weights[0]
    ours = fg_ari(weights, seg)
    assert ours.shape == (b,)
    pred = weights.argmax(-1)
    for i in range(b):
        fg = seg[i] != 0
        ref = adjusted_rand_score(seg[i][fg].numpy(), pred[i][fg].numpy())
        assert float(ours[i]) == pytest.approx(ref, abs=1e-10)
    assert float(ours[0]) == pytest.approx(1.0)


def test_fg_ari_ignores_background_and_permutation():
    seg = torch.tensor([[0, 0, 2, 2, 3, 3, 1, 1]])
    perfect = torch.nn.functional.one_hot(torch.tensor([[4, 1, 0, 0, 2, 2, 3, 3]]), 5).float()
    assert float(fg_ari(perfect, seg)[0]) == pytest.approx(1.0)  # bg rays on other slots do not matter
    # relabelling slots leaves ARI unchanged
    perm = perfect[..., torch.tensor([3, 0, 4, 1, 2])]
    assert float(fg_ari(perm, seg)[0]) == pytest.approx(1.0)
    # excluding the agent id as well
    assert float(fg_ari(perfect, seg, ignore_ids=(0, 1))[0]) == pytest.approx(1.0)


def test_fg_ari_edge_cases():
    # one foreground object on one slot: 1.0 (sklearn convention); split over two slots: 0.0 (as sklearn)
    seg = torch.tensor([[0, 2, 2, 2, 2]])
    one = torch.nn.functional.one_hot(torch.tensor([[0, 1, 1, 1, 1]]), 3).float()
    split = torch.nn.functional.one_hot(torch.tensor([[0, 1, 1, 2, 2]]), 3).float()
    assert float(fg_ari(one, seg)[0]) == 1.0 == adjusted_rand_score([2, 2, 2, 2], [1, 1, 1, 1])
    assert float(fg_ari(split, seg)[0]) == pytest.approx(adjusted_rand_score([2, 2, 2, 2], [1, 1, 2, 2]))
    # all background: undefined -> nan, left out of the mean
    bg = torch.zeros(2, 5, dtype=torch.long)
    bg[1, 1:] = 2
    vals = fg_ari(torch.cat([one, one]), bg)
    assert math.isnan(float(vals[0])) and float(vals[1]) == 1.0
    assert mean_ignoring_nan(vals) == 1.0
    assert math.isnan(mean_ignoring_nan(torch.tensor([float("nan")])))


def test_fg_ari_shape_errors():
    with pytest.raises(ValueError, match=r"\[B, R, N\]"):
        fg_ari(torch.rand(2, 5), torch.zeros(2, 5))
    with pytest.raises(ValueError, match="same shape"):
        adjusted_rand_index(torch.zeros(2, 3, dtype=torch.long), torch.zeros(2, 4, dtype=torch.long))


# ---------------------------------------------------------------- matching
def _weights_from_assign(assign, n):
    return torch.nn.functional.one_hot(assign, n).float()


def test_matching_recovers_permutation():
    g = torch.Generator().manual_seed(2)
    b, r, k, n = 4, 300, 3, 6
    seg = torch.randint(0, 2 + k, (b, r), generator=g)
    perms = torch.stack([torch.randperm(n - 2, generator=g)[:k] + 2 for _ in range(b)])  # object -> slot
    assign = torch.zeros(b, r, dtype=torch.long)
    assign[seg == 1] = 1
    for i in range(b):
        for o in range(k):
            assign[i][seg[i] == 2 + o] = perms[i, o]
    # corrupt a few rays: matching must still find the best slot
    noise = torch.rand(b, r, generator=g) < 0.1
    assign[noise] = torch.randint(0, n, (int(noise.sum()),), generator=g)
    m = match_slots_to_objects(_weights_from_assign(assign, n), seg, k, candidate_slots=range(2, n))
    assert torch.equal(m.slot_index, perms)
    assert m.iou.shape == (b, k) and (m.iou > 0.7).all() and m.visible.all()
    slots = torch.randn(b, n, 8)
    matched = gather_slots(slots, m.slot_index)
    assert torch.equal(matched[2, 1], slots[2, perms[2, 1]])


def test_matching_distinct_slots_and_errors():
    seg = torch.tensor([[2, 2, 3, 3, 0]])
    # both objects prefer slot 0 by IoU; the second must take another
    assign = torch.tensor([[0, 0, 0, 1, 1]])
    m = match_slots_to_objects(_weights_from_assign(assign, 3), seg, 2)
    assert sorted(m.slot_index[0].tolist()) == [0, 1] and m.slot_index[0, 0] == 0
    invisible = match_slots_to_objects(_weights_from_assign(assign, 3), seg, 3)
    assert invisible.visible[0].tolist() == [True, True, False]
    with pytest.raises(ValueError, match="cannot match 3 objects"):
        match_slots_to_objects(_weights_from_assign(assign, 3), seg, 3, candidate_slots=[1, 2])
    with pytest.raises(ValueError, match="candidate_slots"):
        match_slots_to_objects(_weights_from_assign(assign, 3), seg, 1, candidate_slots=[5])


# ---------------------------------------------------------------- DCI
def _block_code(rng, factors, block_dim, noise=0.05):
    cols = []
    for j in range(factors.shape[1]):
        emb = rng.normal(size=(int(factors[:, j].max()) + 1, block_dim))
        cols.append(emb[factors[:, j]])
    code = np.concatenate(cols, axis=1)
    return code + noise * rng.normal(size=code.shape)


def test_dci_disentangled_vs_mixed():
    rng = np.random.default_rng(0)
    p, f, bd = 300, 4, 3
    fac = rng.integers(0, 4, size=(p, f))
    code = _block_code(rng, fac, bd)
    good = compute_dci(code, fac, num_blocks=f, n_estimators=10)
    assert good.disentanglement > 0.9 and good.completeness > 0.9 and good.informativeness > 0.9
    assert good.importance.shape == (f, f) and good.unit_importance.shape == (f * bd, f)
    assert np.array_equal(good.importance.argmax(axis=0), np.arange(f))
    mixed = compute_dci(code @ rng.normal(size=(f * bd, f * bd)), fac, num_blocks=f, n_estimators=10)
    assert mixed.disentanglement < 0.4 and mixed.completeness < 0.4
    # pure noise: informativeness near chance (0.25)
    noise = compute_dci(rng.normal(size=code.shape), fac, num_blocks=f, n_estimators=10)
    assert noise.informativeness < 0.5


def test_dci_continuous_position_and_position_blocks():
    rng = np.random.default_rng(1)
    p = 300
    shape = rng.integers(0, 3, size=p)
    color = rng.integers(0, 4, size=p)
    xy = rng.uniform(-0.2, 0.2, size=(p, 2))
    code = np.concatenate(
        [
            _block_code(rng, np.stack([color, shape], 1), 2),
            xy[:, :1] * 5 + 0.01 * rng.normal(size=(p, 2)),
            xy[:, 1:] * 5 + 0.01 * rng.normal(size=(p, 2)),
        ],
        axis=1,
    )  # blocks: 0 color, 1 shape, 2 x, 3 y
    factors = np.concatenate([shape[:, None], color[:, None], xy], axis=1)
    res = compute_dci(code, factors, 4, factor_names=["shape", "color", "x", "y"], n_estimators=10)
    assert res.disentanglement > 0.8 and res.informativeness > 0.8
    blocks, fallback = find_position_blocks(res.importance, res.factor_names)
    assert blocks == [2, 3] and not fallback
    d = res.to_dict()
    assert set(d) >= {"D", "C", "I", "importance", "test_accuracy"}


def test_find_position_blocks_fallback_and_static_kept():
    imp = np.array([[0.6, 0.2, 0.2], [0.8, 0.1, 0.1]])  # no block is position-dominated
    blocks, fallback = find_position_blocks(imp, ["color", "x", "y"])
    assert fallback and blocks == [0]
    all_pos = np.array([[0.0, 1.0], [0.1, 0.9]])
    blocks, _ = find_position_blocks(all_pos, ["color", "x"], position_factors=["x"])
    assert blocks == [0]  # both blocks are position-dominated; the less position-like one (1) stays static
    with pytest.raises(ValueError, match="position factors"):
        find_position_blocks(imp, ["a", "b", "c"])


def test_dci_scores_reference_and_errors():
    d, c, pb, pf = dci_scores(np.eye(3))
    assert d == pytest.approx(1.0) and c == pytest.approx(1.0)
    d, c, _, _ = dci_scores(np.ones((3, 3)))
    assert d == pytest.approx(0.0, abs=1e-6) and c == pytest.approx(0.0, abs=1e-6)
    rng = np.random.default_rng(0)
    fac = np.stack([rng.integers(0, 3, 50), np.zeros(50, dtype=int)], 1)
    res = compute_dci(rng.normal(size=(50, 4)), fac, 2, factor_names=["a", "const"], n_estimators=5)
    assert res.skipped == ["const"] and res.factor_names == ["a"]
    with pytest.raises(ValueError, match="divisible"):
        compute_dci(rng.normal(size=(50, 5)), fac, 2, n_estimators=5)
    with pytest.raises(ValueError, match=r"codes \[P, D\]"):
        compute_dci(rng.normal(size=(50, 4)), fac[:10], 2)


def test_dci_deterministic():
    rng = np.random.default_rng(3)
    fac = rng.integers(0, 3, size=(120, 2))
    code = _block_code(rng, fac, 2, noise=0.5)
    a = compute_dci(code, fac, 2, n_estimators=5, seed=4)
    b = compute_dci(code, fac, 2, n_estimators=5, seed=4)
    assert a.disentanglement == b.disentanglement and np.array_equal(a.importance, b.importance)


# ---------------------------------------------------------------- RL metrics (Eq. 11-16) and the task functions
def test_rl_metrics_are_the_task_functions_in_float64():
    """blockrl.metrics.rl scores with blockrl.envs.task's reward and success, in float64, as an independent
    numpy computation does."""
    from blockrl.envs.task import goal_distance, is_success, push_reward
    from blockrl.metrics import rl

    g = torch.Generator().manual_seed(3)
    ach = torch.cat([torch.rand(40, 3, 2, generator=g) * 0.1, torch.zeros(40, 3, 1)], -1)  # z is ignored
    des = torch.cat([torch.rand(40, 3, 2, generator=g) * 0.1, torch.ones(40, 3, 1)], -1)
    a, d = ach[..., :2].double().numpy(), des[..., :2].double().numpy()
    dist = np.sqrt(((a - d) ** 2).sum(-1))
    np.testing.assert_allclose(rl.object_distances(ach, des), dist, rtol=1e-15)
    np.testing.assert_array_equal(rl.object_distances(ach, des), goal_distance(a, d))
    np.testing.assert_array_equal(rl.reward(ach, des), push_reward(a, d))
    np.testing.assert_allclose(rl.reward(ach, des), -dist.mean(-1), rtol=1e-15)
    np.testing.assert_array_equal(rl.success(ach, des, 0.06), (dist < 0.06).all(-1).astype(np.float64))
    np.testing.assert_array_equal(rl.success(ach, des, 0.06), is_success(a, d, 0.06))
    assert 0 < rl.success(ach, des, 0.06).mean() < 1
    # the float32 torch path (env, replay) agrees with the float64 one to float32 precision
    np.testing.assert_allclose(push_reward(ach, des).numpy(), rl.reward(ach, des), rtol=1e-6)
    np.testing.assert_array_equal(is_success(ach, des, 0.06).numpy(), rl.success(ach, des, 0.06) == 1)
    with pytest.raises(ValueError, match=r"must both be \[..., K, 2\] positions"):
        rl.reward(np.zeros((2, 2)), np.zeros((2, 3)))


def test_position_r2_is_high_from_the_block_holding_position_and_near_zero_from_noise():
    from blockrl.metrics.dci import position_r2

    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.2, 0.2, size=(400, 2))
    noise = rng.normal(size=(400, 4))
    codes = np.concatenate([noise[:, :2], xy + 0.005 * rng.normal(size=(400, 2)), noise[:, 2:]], 1)  # 3 blocks of 2
    good = position_r2(codes, xy, [1], num_blocks=3, n_estimators=50)
    bad = position_r2(codes, xy, [0], num_blocks=3, n_estimators=50)
    assert good["r2_blocks"] > 0.95 and good["r2_all_units"] > 0.9 and good["test_objects"] == 100
    assert bad["r2_blocks"] < 0.1
    with pytest.raises(ValueError, match="do not split into 4 blocks"):
        position_r2(codes, xy, [1], num_blocks=4)

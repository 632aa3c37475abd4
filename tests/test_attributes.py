"""Attribute vocabulary and splits (paper Fig. 4): each split spawns only its own (shape, color) combinations."""
import numpy as np
import pytest

from blockrl.envs import attributes as A


def _draw(split, n=400, k=3, **kw):
    sampler = A.AttributeSampler(split, **kw)
    rng = np.random.default_rng(0)
    return [sampler.sample(rng, k) for _ in range(n)]


def test_factor_ids_are_stable():
    # ids are what datasets and checkpoints store: these values must never change
    assert A.SHAPES[:3] == ("cube", "cylinder", "cone")
    assert A.SIZES == ("small", "large")
    assert A.COLOR_NAMES[:9] == ("red", "green", "blue", "yellow", "purple", "cyan", "orange", "brown", "gray")
    assert len(A.TRAIN_COLORS) == 9 and len(A.UNSEEN_COLORS) == 6
    assert not set(A.TRAIN_COLORS) & set(A.UNSEEN_COLORS)
    spec = A.ObjectSpec("cone", "large", "blue")
    assert spec.factors() == [2, 1, 2]
    assert A.shape_id("cylinder") == 1 and A.size_id("small") == 0 and A.color_id("pink") == 9
    assert all(0.0 <= c <= 1.0 for rgb in A.COLORS.values() for c in rgb)


def test_train_never_spawns_cg_or_ood_combinations():
    heldout = set(A.DEFAULT_HELDOUT_PAIRS)
    seen_pairs = set()
    for specs in _draw("train"):
        for s in specs:
            pair = (s.shape, s.color)
            assert pair not in heldout, pair
            assert s.color in A.TRAIN_COLORS
            seen_pairs.add(pair)
    # and it does cover every allowed combination, every shape and every training color
    assert seen_pairs == set(A.AttributeSampler("train").allowed_pairs())
    assert {p[0] for p in seen_pairs} == set(A.ENV_SHAPES)
    assert {p[1] for p in seen_pairs} == set(A.TRAIN_COLORS)


@pytest.mark.parametrize("split", ["id", "cg", "cg_same_color", "ood"])
def test_each_split_spawns_only_its_own(split):
    allowed = set(A.AttributeSampler(split).allowed_pairs())
    for specs in _draw(split, n=200):
        for s in specs:
            assert (s.shape, s.color) in allowed
            assert s.size in A.SIZES
    if split in ("cg", "cg_same_color"):
        assert allowed == set(A.DEFAULT_HELDOUT_PAIRS)
    if split == "ood":
        assert {c for _, c in allowed} == set(A.UNSEEN_COLORS)
    if split == "id":
        assert allowed == set(A.AttributeSampler("train").allowed_pairs())


def test_cg_same_color_has_two_objects_of_one_color():
    for specs in _draw("cg_same_color", n=200, k=2):
        assert specs[0].color == specs[1].color


def test_heldout_pairs_come_from_config():
    pairs = [("cube", "red")]
    train = A.AttributeSampler("train", heldout_pairs=pairs)
    assert ("cube", "red") not in train.allowed_pairs()
    assert A.AttributeSampler("cg", heldout_pairs=pairs).allowed_pairs() == (("cube", "red"),)


def test_sampling_is_deterministic():
    a = _draw("train", n=20)
    b = _draw("train", n=20)
    assert a == b


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(split="nope"), "split"),
        (dict(shapes=("cube", "torus")), "shape"),
        (dict(heldout_pairs=[("cube", "pink")]), "color"),
        (dict(heldout_pairs=[("cube",)]), "held-out pair"),
    ],
)
def test_bad_names_raise_with_allowed_values(kwargs, match):
    with pytest.raises(ValueError, match=match) as err:
        A.AttributeSampler(**kwargs)
    assert "allowed" in str(err.value) or "must be" in str(err.value)

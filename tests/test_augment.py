"""rl.shuffle_tags: the objects' index tags permuted per replay sample (blockrl/replay/augment.py)."""
import copy

import pytest
import torch
from tensordict import TensorDict

from blockrl.encoders.state import StateEncoder
from blockrl.replay.augment import permute_object_tags
from blockrl.rl.replay import SLOT_KEYS
from blockrl.rl.run import make_run
from test_train import make_cfg

K, B = 3, 64


def _scene(seed=0):
    g = torch.Generator().manual_seed(seed)
    enc = StateEncoder(K, identity="index")
    pos = torch.rand(B, K, 3, generator=g) - 0.5
    goal = torch.rand(B, K, 2, generator=g) - 0.5
    ee = torch.rand(B, 3, generator=g) - 0.5
    factors = torch.zeros(B, K, 3, dtype=torch.long)
    batch = TensorDict({"slots": enc.encode_state(pos, factors, ee), "goal_slots": enc.encode_goal(goal, factors, pos),
                        "next": {"slots": enc.encode_state(pos + 0.01, factors, ee)}}, [B])
    return enc, batch, (pos, goal, ee, factors)


def _tags(slots, enc):
    """Each object slot's tag index: the argmax of its first static block."""
    d = enc.block_dim
    return slots[:, 2:, d:2 * d].argmax(-1)


def test_shuffled_tags_are_a_per_sample_permutation_shared_by_every_key_and_positions_stay():
    enc, batch, _ = _scene()
    before = batch.clone()
    out = permute_object_tags(batch, enc.layout, SLOT_KEYS, torch.Generator().manual_seed(1))
    assert (batch == before).all()  # the input is untouched
    tags = _tags(out["slots"], enc)
    assert torch.equal(tags.sort(-1).values, torch.arange(K).expand(B, K))  # a permutation in every sample
    assert len({tuple(t.tolist()) for t in tags}) > 3  # and not the same one
    for key in ("goal_slots", ("next", "slots")):
        assert torch.equal(_tags(out[key], enc), tags)
    d = enc.block_dim
    for key in ("slots", "goal_slots", ("next", "slots")):
        torch.testing.assert_close(out[key][..., :d], batch[key][..., :d])  # positions (block 0)
        torch.testing.assert_close(out[key][:, :2], batch[key][:, :2])  # background and agent


def test_shuffling_tags_equals_naming_the_objects_in_another_order():
    """The symmetry it relies on: object i with tag p(i) is the scene whose object p(i) is object i."""
    enc, batch, (pos, goal, ee, factors) = _scene()
    out = permute_object_tags(batch, enc.layout, SLOT_KEYS, torch.Generator().manual_seed(2))
    order = _tags(out["slots"], enc).argsort(-1)  # order[s, j]: the object that carries tag j
    rows = torch.arange(B)[:, None]
    renamed = enc.encode_state(pos[rows, order], factors, ee)
    renamed_goal = enc.encode_goal(goal[rows, order], factors, pos[rows, order])
    slot = 2 + order
    torch.testing.assert_close(out["slots"][rows, slot], renamed[:, 2:])
    torch.testing.assert_close(out["goal_slots"][rows, slot], renamed_goal[:, 2:])


def test_the_same_generator_state_gives_the_same_permutations():
    enc, batch, _ = _scene()
    a = permute_object_tags(batch, enc.layout, SLOT_KEYS, torch.Generator().manual_seed(3))
    b = permute_object_tags(batch, enc.layout, SLOT_KEYS, torch.Generator().manual_seed(3))
    assert (a == b).all()


def _two_object_cfg(**rl):
    cfg = make_cfg(frames=24, batch_size=128, shuffle_tags=True, **rl)
    cfg["env"] = {"_target_": "blockrl.envs.FrankaPushEnv", "num_objects": 2, "render": False}
    cfg["encoder"].update(num_objects=2, identity="index")
    return cfg


def _update_batch(tr):
    """The batch the critic loss sees in one TD3 update (``run.updater.step()``)."""
    seen = {}
    value_loss = tr.loss.value_loss

    def spy(batch):
        seen["batch"] = batch
        return value_loss(batch)

    tr.loss.value_loss = spy
    tr.updater.step()
    return seen["batch"]


def test_updates_run_on_shuffled_tags_and_stays_deterministic(tmp_path):
    cfg = _two_object_cfg(normalize_slots=False)
    batches = []
    for run in ("a", "b"):
        tr = make_run(copy.deepcopy(cfg), tmp_path / run)
        tr.buffer.extend(tr.env.rollout(tr.task.horizon, break_when_any_done=False))
        batches.append(_update_batch(tr))
    tags = _tags(batches[0]["slots"], tr.encoder)
    assert (tags[:, 0] == 1).any() and (tags[:, 0] == 0).any()  # both orders reach the loss
    assert torch.equal(_tags(batches[0]["goal_slots"], tr.encoder), tags)
    assert (batches[0].select(*SLOT_KEYS) == batches[1].select(*SLOT_KEYS)).all()


@pytest.mark.parametrize("encoder, match", [
    ({"identity": "factors"}, "needs encoder=state with encoder.identity=index"),
    ({"visible_objects": 1}, "would un-hide it"),
])
def test_shuffle_tags_refuses_slots_whose_tags_are_not_arbitrary(tmp_path, encoder, match):
    cfg = _two_object_cfg()
    cfg["encoder"].update(encoder)
    with pytest.raises(ValueError, match=match):
        make_run(cfg, tmp_path)
    assert not any(tmp_path.iterdir())  # refused before anything is written

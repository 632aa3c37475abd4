"""encoder=state: layout, block contents, goal slots, errors, and that BT runs on it and matches objects."""
import os

import pytest
import torch
from tensordict import TensorDict

from blockrl.encoders.state import StateEncoder
from blockrl.envs.attributes import COLOR_NAMES, SHAPES, SIZE_HALF_EXTENT, SIZES
from blockrl.policies import get_policy, match_goal_objects

torch.set_num_threads(1)


def scene(b=4, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, k, 3, generator=g) * 0.4 - 0.2
    factors = torch.stack(
        [
            torch.randint(len(SHAPES), (b, k), generator=g),
            torch.randint(len(SIZES), (b, k), generator=g),
            torch.randint(len(COLOR_NAMES), (b, k), generator=g),
        ],
        dim=-1,
    )
    ee = torch.rand(b, 3, generator=g) * 0.4
    return pos, factors, ee


def test_layout():
    enc = StateEncoder(3)
    lay = enc.layout
    width = max(3, len(SHAPES), len(SIZES), len(COLOR_NAMES))
    assert (lay.num_slots, lay.slot_dim, lay.num_blocks, lay.block_dim) == (5, 4 * width, 4, width)
    assert lay.background == (0,) and lay.agent == (1,) and lay.objects == (2, 3, 4)
    assert lay.position_blocks == (0,) and lay.static_blocks == (1, 2, 3)
    assert StateEncoder(2, block_dim=32).layout.slot_dim == 128


def test_blocks_and_positions():
    enc = StateEncoder(3, position_scale=4.0, position_center=(0.1, 0.0, 0.0))
    pos, factors, ee = scene()
    s = enc.encode_state(pos, factors, ee)
    lay = enc.layout
    assert s.shape == (4, lay.num_slots, lay.slot_dim) and s.dtype == torch.float32
    blocks = s.view(4, lay.num_slots, lay.num_blocks, lay.block_dim)
    obj = blocks[:, list(lay.objects)]
    expect = (pos - torch.tensor([0.1, 0.0, 0.0])) * 4.0
    torch.testing.assert_close(obj[..., 0, :3], expect)
    assert (obj[..., 0, 3:] == 0).all()
    for j, n in enumerate((len(SHAPES), len(SIZES), len(COLOR_NAMES))):
        onehot = obj[..., 1 + j, :]
        assert (onehot.sum(-1) == 1).all() and (onehot[..., n:] == 0).all()
        assert torch.equal(onehot.argmax(-1), factors[..., j])
    agent = blocks[:, lay.agent[0]]
    torch.testing.assert_close(agent[:, 0, :3], (ee - torch.tensor([0.1, 0.0, 0.0])) * 4.0)
    assert (agent[:, 1:] == 0).all() and (agent[:, 0, 3:] == 0).all()
    assert (blocks[:, lay.background[0]] == 0).all()


def test_xy_positions_and_leading_dims():
    enc = StateEncoder(2, position_dims=2, position_scale=1.0)
    pos, factors, ee = scene(6, 2)
    s = enc(pos.view(2, 3, 2, 3), factors.view(2, 3, 2, 3), ee.view(2, 3, 3))
    assert s.shape == (2, 3, 4, enc.layout.slot_dim)
    blocks = s.view(6, 4, 4, -1)
    torch.testing.assert_close(blocks[:, 2:, 0, :2], pos[..., :2])
    assert (blocks[:, 2:, 0, 2:] == 0).all()
    # unbatched
    assert enc(pos[0], factors[0], ee[0]).shape == (4, enc.layout.slot_dim)


def test_goal_slots():
    enc = StateEncoder(3, position_scale=1.0, goal_ee_pos=(0.0, 0.1, 0.2), table_height=0.3)
    pos, factors, ee = scene()
    desired = torch.rand(4, 3, 2) * 0.2
    g = enc.encode_goal(desired, factors, object_pos=pos)
    blocks = g.view(4, 5, 4, -1)
    torch.testing.assert_close(blocks[:, 2:, 0, :2], desired)
    torch.testing.assert_close(blocks[:, 2:, 0, 2], pos[..., 2])  # height now = height at the goal
    torch.testing.assert_close(blocks[:, 1, 0, :3], torch.tensor([0.0, 0.1, 0.2]).expand(4, 3))
    # static blocks identical to the current slots'
    s = enc.encode_state(pos, factors, ee).view(4, 5, 4, -1)
    assert torch.equal(s[:, 2:, 1:], blocks[:, 2:, 1:])
    # without object_pos: table height + half extent of the size; explicit goal agent
    g2 = enc.encode_goal(desired, factors, goal_ee_pos=ee).view(4, 5, 4, -1)
    half = torch.tensor([SIZE_HALF_EXTENT[s] for s in SIZES])[factors[..., 1]]
    torch.testing.assert_close(g2[:, 2:, 0, 2], 0.3 + half)
    torch.testing.assert_close(g2[:, 1, 0, :3], ee)


def test_encode_tensordict():
    enc = StateEncoder(3)
    pos, factors, ee = scene()
    td = TensorDict(object_pos=pos, object_factors=factors, ee_pos=ee, desired_goal=pos[..., :2] + 0.05, batch_size=[4])
    s, g = enc.encode_tensordict(td)
    torch.testing.assert_close(s, enc.encode_state(pos, factors, ee))
    torch.testing.assert_close(g, enc.encode_goal(pos[..., :2] + 0.05, factors, pos))
    with pytest.raises(KeyError, match="desired_goal"):
        enc.encode_tensordict(td.exclude("desired_goal"))


def test_errors():
    enc = StateEncoder(3)
    pos, factors, ee = scene()
    with pytest.raises(ValueError, match=r"\[\*, 3, 3\]"):
        enc.encode_state(pos[:, :2], factors, ee)
    with pytest.raises(ValueError, match="integer"):
        enc.encode_state(pos, factors.float(), ee)
    bad = factors.clone()
    bad[0, 0, 2] = len(COLOR_NAMES)
    with pytest.raises(ValueError, match="column 2"):
        enc.encode_state(pos, bad, ee)
    with pytest.raises(ValueError, match="desired_goal"):
        enc.encode_goal(pos, factors)
    with pytest.raises(ValueError, match="block_dim"):
        StateEncoder(2, block_dim=4)
    with pytest.raises(ValueError, match="position_dims"):
        StateEncoder(2, position_dims=1)
    with pytest.raises(ValueError, match="num_objects"):
        StateEncoder(0)


def test_policies_run_on_state_slots_and_bt_matches_objects():
    torch.manual_seed(0)
    enc = StateEncoder(3)
    pos, _, ee = scene()
    factors = torch.tensor([[0, 0, 0], [1, 1, 3], [2, 0, 5]]).expand(4, 3, 3)  # distinct objects
    s = enc.encode_state(pos, factors, ee)
    perm = torch.tensor([2, 0, 1])
    desired = torch.rand(4, 3, 2) * 0.2
    g = enc.encode_goal(desired[:, perm], factors[:, perm], pos[:, perm])  # goal objects in another order
    lay = enc.layout
    obj = list(lay.objects)
    _, p = match_goal_objects(s[:, obj], g[:, obj], lay.static_blocks, lay.num_blocks)
    assert torch.equal(perm[p], torch.arange(3).expand(4, 3))  # every object matched to its own goal
    for name in ("eit", "bt", "mlp"):
        f = get_policy(name, mlp_hidden=32, **({} if name == "mlp" else {"embed_dim": 16, "num_heads": 2}))
        td = TensorDict(slots=s, goal_slots=g, batch_size=[4])
        f.make_critic(lay)(f.make_actor(lay)(td))
        assert td["action"].shape == (4, 3) and td["state_action_value"].shape == (4, 1)


def test_hydra_config():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    conf = os.path.join(os.path.dirname(__file__), "..", "blockrl", "conf")
    with initialize_config_dir(config_dir=os.path.abspath(conf), version_base="1.3"):
        cfg = compose(overrides=["+encoder=state", "+env={num_objects: 2}"])
        enc = instantiate(cfg.encoder)
        assert isinstance(enc, StateEncoder) and enc.layout.objects == (2, 3)
        cfg = compose(overrides=["+encoder=state"])  # no env group: defaults to 1 object
        assert instantiate(cfg.encoder).num_objects == 1


def test_default_goal_agent_is_the_parked_robot():
    """The goal agent default mirrors the env's goal renders (robot parked); fails if PARK_QPOS changes."""
    pytest.importorskip("mujoco")
    from blockrl.encoders.state import PARKED_EE_POS
    from blockrl.envs.scene import TabletopScene

    scene = TabletopScene(num_objects=1, image_size=16, max_views=1)
    try:
        scene.park_robot()
        torch.testing.assert_close(torch.tensor(scene.ee_pos(), dtype=torch.float32),
                                   torch.tensor(PARKED_EE_POS), atol=2e-3, rtol=0)
    finally:
        close = getattr(scene, "close", None)
        if close is not None:
            close()


def test_identity_modes_fill_the_static_blocks_and_keep_the_layout():
    pos = torch.rand(4, 2, 3)
    fac = torch.tensor([[0, 1, 3], [2, 0, 7]]).expand(4, 2, 3)
    ee = torch.rand(4, 3)
    full = StateEncoder(2, identity="factors")
    index = StateEncoder(2, identity="index")
    none = StateEncoder(2, identity="none")
    assert full.layout == index.layout == none.layout
    d = full.block_dim
    a, b, c = (e.encode_state(pos, fac, ee) for e in (full, index, none))
    for s in (a, b, c):  # positions and the agent slot never depend on the mode
        torch.testing.assert_close(s[..., 2:, :d], a[..., 2:, :d])
        torch.testing.assert_close(s[..., :2, :], a[..., :2, :])
    assert torch.equal(c[..., 2:, d:], torch.zeros_like(c[..., 2:, d:]))
    torch.testing.assert_close(b[..., 2:, d:d + 2], torch.eye(2).expand(4, 2, 2))  # object i tagged i, constant
    assert torch.equal(b[..., 2:, d + 2:], torch.zeros_like(b[..., 2:, d + 2:]))
    g = index.encode_goal(torch.rand(4, 2, 2), fac, pos)
    assert torch.equal(g[..., 2:, d:], b[..., 2:, d:])  # goal object i carries object i's tag
    assert a[..., 2:, d:].sum() == 2 * 4 * 3  # one-hot attributes: three ones per object
    with pytest.raises(ValueError, match="identity"):
        StateEncoder(2, identity="colour")


def test_visible_objects_zeroes_the_hidden_objects_in_state_and_goal():
    pos, fac, ee = scene(b=4, k=3)
    goal_xy = torch.rand(4, 3, 2)
    full, part = StateEncoder(3, identity="index"), StateEncoder(3, identity="index", visible_objects=1)
    assert full.layout == part.layout
    for a, b in ((full.encode_state(pos, fac, ee), part.encode_state(pos, fac, ee)),
                 (full.encode_goal(goal_xy, fac, pos), part.encode_goal(goal_xy, fac, pos))):
        torch.testing.assert_close(b[..., :3, :], a[..., :3, :])  # background, agent and object 1 unchanged
        assert torch.equal(b[..., 3:, :], torch.zeros_like(b[..., 3:, :]))  # objects 2 and 3: zero slots
        assert a[..., 3:, :].abs().sum() > 0
    none = StateEncoder(3, visible_objects=0).encode_state(pos, fac, ee)
    assert torch.equal(none[..., 2:, :], torch.zeros_like(none[..., 2:, :]))
    for bad in (-1, 4):
        with pytest.raises(ValueError, match="visible_objects must be in 0..num_objects=3"):
            StateEncoder(3, visible_objects=bad)

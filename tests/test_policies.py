"""Policies: shapes, ranges, layout use, permutation invariance, matching, TD3Loss twin compatibility, errors."""
import itertools
import os
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import linear_sum_assignment
from tensordict import TensorDict

from blockrl.encoders.layout import SlotLayout
from blockrl.policies import (
    BTPolicy,
    EITPolicy,
    MLPPolicy,
    PolicyFactory,
    get_policy,
    hungarian_match,
    make_actor,
    make_critic,
    match_goal_objects,
    matching_cost,
)
from blockrl.policies.matching import assign_bruteforce, assign_scipy
from policy_bench import make_td3_loss, random_batch  # benchmarks/ (on sys.path via tests/conftest.py)

torch.set_num_threads(1)
os.environ.setdefault("RL_WARNINGS", "False")

SMALL = dict(embed_dim=16, num_heads=2, mlp_hidden=32, head_layers=2)
# background and agent deliberately not at 0/1: policies must read the layout, not assume indices
LAYOUT = SlotLayout(
    num_slots=5, slot_dim=24, background=(3,), agent=(0,), objects=(4, 1, 2), num_blocks=4, position_blocks=(1,)
)
K = len(LAYOUT.objects)


def factory(name: str) -> PolicyFactory:
    return get_policy(name, **({"mlp_hidden": 32, "num_layers": 2} if name == "mlp" else SMALL))


def slots(*lead, layout=LAYOUT, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*lead, layout.num_slots, layout.slot_dim, generator=g)


def permute_objects(x, perm, layout=LAYOUT):
    """Permute the object slots of ``x`` among the layout's object indices."""
    idx = torch.tensor(layout.objects)
    out = x.clone()
    out[..., idx, :] = x[..., idx[torch.as_tensor(perm)], :]
    return out


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_shapes_and_ranges(name):
    torch.manual_seed(0)
    f = factory(name)
    actor, critic = f.make_actor(LAYOUT), f.make_critic(LAYOUT)
    assert actor.in_keys == ["slots", "goal_slots"] and actor.out_keys == ["action"]
    assert critic.in_keys == ["slots", "goal_slots", "action"] and critic.out_keys == ["state_action_value"]
    td = TensorDict(slots=10 * slots(2, 5), goal_slots=10 * slots(2, 5, seed=1), batch_size=[2, 5])
    actor(td)
    assert td["action"].shape == (2, 5, 3)
    assert td["action"].abs().max() <= 1 and td["action"].std() > 0
    critic(td)
    assert td["state_action_value"].shape == (2, 5, 1) and torch.isfinite(td["state_action_value"]).all()
    # unbatched input
    a = actor.module(slots(), slots(seed=1))
    assert a.shape == (3,)


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_batch_elements_independent(name):
    """Per-sample outputs equal batched outputs (no leakage through matching or reshapes)."""
    torch.manual_seed(0)
    net = factory(name).build_net(LAYOUT, critic=True)
    s, g, a = slots(6), slots(6, seed=1), torch.rand(6, 3) * 2 - 1
    full = net(s, g, a)
    single = torch.stack([net(s[i], g[i], a[i]) for i in range(6)])
    torch.testing.assert_close(full, single, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_background_is_ignored(name):
    torch.manual_seed(0)
    net = factory(name).build_net(LAYOUT, critic=False)
    s, g = slots(4), slots(4, seed=1)
    out = net(s, g)
    s2, g2 = s.clone(), g.clone()
    s2[..., LAYOUT.background, :] = 100.0
    g2[..., LAYOUT.background, :] = -7.0
    torch.testing.assert_close(net(s2, g2), out)
    s3 = s.clone()
    s3[..., LAYOUT.agent, :] += 1.0  # but the agent slot is used
    assert not torch.allclose(net(s3, g), out)


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_actor_and_critic_objects_hide_the_later_object_slots_from_one_network(name):
    """policy.actor_objects / critic_objects=N: that network ignores object slots after the first N (state and
    goal), the other network of the pair still reads them, and TD3Loss (vmapped twins included) runs on it."""
    torch.manual_seed(0)
    first, rest = LAYOUT.objects[:1], list(LAYOUT.objects[1:])
    for side in ("actor", "critic"):
        f = get_policy(name, **{**({"mlp_hidden": 32, "num_layers": 2} if name == "mlp" else SMALL),
                                f"{side}_objects": 1})
        actor, critic = f.build_net(LAYOUT, critic=False), f.build_net(LAYOUT, critic=True)
        s, g, a = slots(4), slots(4, seed=1), torch.rand(4, 3) * 2 - 1
        s2, g2 = s.clone(), g.clone()
        s2[..., rest, :] += 3.0
        g2[..., rest, :] -= 2.0
        s3 = s.clone()
        s3[..., first, :] += 1.0
        blind, seeing = (actor, critic) if side == "actor" else (critic, actor)
        args = (lambda net, x, y: (x, y, a) if net.critic else (x, y))
        torch.testing.assert_close(blind(*args(blind, s2, g2)), blind(*args(blind, s, g)))
        assert not torch.allclose(blind(*args(blind, s3, g)), blind(*args(blind, s, g)))
        assert not torch.allclose(seeing(*args(seeing, s2, g2)), seeing(*args(seeing, s, g)))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = make_td3_loss(f, LAYOUT)(random_batch(LAYOUT, 8))
        assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_qvalue"])
    with pytest.raises(ValueError, match=f"policy.critic_objects={K + 1}, but the layout has {K} object slots"):
        get_policy(name, critic_objects=K + 1).make_critic(LAYOUT)


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_per_object_critic_is_additive_over_objects_and_order_free(name):
    """policy.critic_form=per_object: the value is a mean of one term per object, so moving two objects changes
    it by the sum of what each move does alone, and a joint permutation of objects and goals leaves it as is;
    the actor is the policy's own."""
    torch.manual_seed(0)
    f = get_policy(name, **({"mlp_hidden": 32, "num_layers": 2} if name == "mlp" else SMALL),
                   critic_form="per_object")
    critic, actor = f.build_net(LAYOUT, critic=True), f.build_net(LAYOUT, critic=False)
    assert isinstance(actor, type(factory(name).build_net(LAYOUT, critic=False)))
    s, g, a = slots(6), slots(6, seed=1), torch.rand(6, 3) * 2 - 1
    pos = slice(LAYOUT.position_blocks[0] * LAYOUT.block_dim, (LAYOUT.position_blocks[0] + 1) * LAYOUT.block_dim)
    o2, o3 = LAYOUT.objects[1], LAYOUT.objects[2]

    shift = {o2: 1.5, o3: -2.0}

    def moved(*objs):
        x = s.clone()
        for o in objs:
            x[:, o, pos] += shift[o]
        return x

    q = lambda x, y=g: critic(x, y, a)
    torch.testing.assert_close(q(moved(o2, o3)) - q(moved(o2)) - q(moved(o3)) + q(s), torch.zeros(6, 1),
                               atol=1e-5, rtol=0)
    assert not torch.allclose(q(moved(o2)), q(s))
    perm = [2, 0, 1]
    torch.testing.assert_close(q(permute_objects(s, perm), permute_objects(g, perm)), q(s), atol=1e-5, rtol=1e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = make_td3_loss(f, LAYOUT)(random_batch(LAYOUT, 8))
    assert torch.isfinite(out["loss_qvalue"])
    with pytest.raises(ValueError, match="policy.critic_form='sum' is not allowed"):
        get_policy(name, critic_form="sum")


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_per_object_static_zero_gives_every_object_the_same_term(name):
    """policy.per_object_static=zero: each term sees no static blocks (identity=index: the index tag), so changing
    an object's and its goal's static blocks together leaves Q as is, and Q is the mean of the term's network on
    each object alone with zeroed static blocks; ``keep`` still reads them. A layout without blocks is refused."""
    torch.manual_seed(0)
    sizes = {"mlp_hidden": 32, "num_layers": 2} if name == "mlp" else SMALL
    nets = {st: get_policy(name, **sizes, critic_form="per_object", per_object_static=st).build_net(LAYOUT, True)
            for st in ("keep", "zero")}
    nets["keep"].load_state_dict(nets["zero"].state_dict())
    bd = LAYOUT.block_dim
    static = torch.tensor([i for b in LAYOUT.static_blocks for i in range(b * bd, (b + 1) * bd)])
    objs, agents = list(LAYOUT.objects), list(LAYOUT.agent)
    s, g, a = slots(5), slots(5, seed=1), torch.rand(5, 3) * 2 - 1
    g[:, objs] = g[:, objs].index_copy(-1, static, s[:, objs][..., static])  # goal object j matches object j
    s2, g2 = s.clone(), g.clone()
    s2[:, objs[1], static] += 0.7  # the same change to object 2 and its goal: the matching pairs them as before
    g2[:, objs[1], static] += 0.7
    torch.testing.assert_close(nets["zero"](s2, g2, a), nets["zero"](s, g, a))
    assert not torch.allclose(nets["keep"](s2, g2, a), nets["keep"](s, g, a))
    alone = lambda x, j: torch.cat([x[:, agents], x[:, [j]].index_fill(-1, static, 0.0)], 1)  # agents keep theirs
    terms = [nets["zero"].term(alone(s, j), alone(g, j), a) for j in objs]
    torch.testing.assert_close(nets["zero"](s, g, a), torch.stack(terms).mean(0), atol=1e-5, rtol=1e-5)
    flat = SlotLayout(num_slots=LAYOUT.num_slots, slot_dim=LAYOUT.slot_dim, background=LAYOUT.background,
                      agent=LAYOUT.agent, objects=LAYOUT.objects)
    with pytest.raises(ValueError, match="per_object_static=zero needs a slot layout with static blocks"):
        get_policy("mlp", critic_form="per_object", per_object_static="zero").build_net(flat, True)
    with pytest.raises(ValueError, match="policy.per_object_static='drop' is not allowed"):
        get_policy(name, per_object_static="drop")


def test_bt_action_encoder_options():
    """policy.action_encoder: the paper's linear action token, or EIT's action MLP; both permutation invariant."""
    torch.manual_seed(0)
    nets = {enc: get_policy("bt", action_encoder=enc, **SMALL).build_net(LAYOUT, critic=True) for enc in ("linear", "mlp")}
    assert isinstance(nets["linear"].action_proj, torch.nn.Linear)
    assert isinstance(nets["mlp"].action_proj, torch.nn.Sequential) and len(nets["mlp"].action_proj) == 3
    s, g, a = slots(5), slots(5, seed=1), torch.rand(5, 3) * 2 - 1
    for net in nets.values():
        out = net(s, g, a)
        assert out.shape == (5, 1)
        torch.testing.assert_close(net(permute_objects(s, (2, 0, 1)), permute_objects(g, (1, 2, 0)), a), out,
                                   rtol=1e-4, atol=1e-5)
        assert not torch.allclose(net(s, g, -a), out)  # the action is used


def test_bt_critic_option_builds_eit_critic_and_keeps_bt_actor():
    """policy.critic=eit: EIT's critic beside the BT actor (an actor-or-critic ablation); bt is the paper's."""
    f = get_policy("bt", critic="eit", **SMALL)
    actor, critic = f.make_actor(LAYOUT).module, f.make_critic(LAYOUT).module
    assert type(actor).__name__ == "BTNet" and type(critic).__name__ == "EITNet"
    assert critic.entity_proj.out_features == SMALL["embed_dim"]
    assert type(get_policy("bt", **SMALL).make_critic(LAYOUT).module).__name__ == "BTNet"
    s, g, a = slots(4), slots(4, seed=1), torch.rand(4, 3) * 2 - 1
    out = critic(s, g, a)
    assert out.shape == (4, 1)
    torch.testing.assert_close(critic(permute_objects(s, (1, 2, 0)), permute_objects(g, (2, 0, 1)), a), out,
                               rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"policy.critic='mlp2'.*\['bt', 'eit', 'mlp'\]"):
        BTPolicy(critic="mlp2")


@pytest.mark.parametrize("name", ["eit", "bt"])
@pytest.mark.parametrize("form", ["flat", "per_object"])
def test_critic_mlp_puts_the_flat_mlp_critic_beside_the_attention_actor(name, form):
    """policy.critic=mlp (not in the paper): the MLP critic, critic_mlp_hidden wide, in the policy's critic form."""
    f = get_policy(name, critic="mlp", critic_mlp_hidden=32, critic_form=form, **SMALL)
    actor, critic = f.make_actor(LAYOUT).module, f.make_critic(LAYOUT).module
    assert type(actor).__name__ == {"eit": "EITNet", "bt": "BTNet"}[name]
    term = critic.term if form == "per_object" else critic
    assert type(critic).__name__ == ("PerObjectCritic" if form == "per_object" else "MLPNet")
    assert type(term).__name__ == "MLPNet" and term.net[0].out_features == 32
    s, g, a = slots(4), slots(4, seed=1), torch.rand(4, 3) * 2 - 1
    assert critic(s, g, a).shape == (4, 1)
    with pytest.raises(ValueError, match=r"policy.critic='bt' is not allowed for policy=eit"):
        get_policy("eit", critic="bt")


@pytest.mark.parametrize("critic", [False, True])
def test_bt_slot_tokens_all_gives_the_current_object_a_direct_path(critic):
    """policy.slot_tokens=all: each current object slot and its matched goal slot also enter the self-attention, so
    the output still reads the current object when Eq. 9's block path is cut; with "agents" (the narrower reading) it
    does not. Invariant to object permutations (joint and goal-only) either way."""
    torch.manual_seed(0)
    nets = {t: get_policy("bt", slot_tokens=t, **SMALL).build_net(LAYOUT, critic=critic) for t in ("agents", "all")}
    assert nets["all"].type_embed.shape[0] == 6 and nets["agents"].type_embed.shape[0] == 4
    s, g = slots(5), slots(5, seed=1)
    args = (torch.rand(5, 3) * 2 - 1,) if critic else ()
    s2 = s.clone()
    s2[:, list(LAYOUT.objects)] += torch.randn(5, K, LAYOUT.slot_dim)
    for t, net in nets.items():
        with torch.no_grad():  # cut the current objects out of h_n: no query content in the block cross-attention
            net.block_proj.weight.zero_()
            net.block_proj.bias.zero_()
        out = net(s, g, *args)
        moved = not torch.allclose(net(s2, g, *args), out, atol=1e-5)
        assert moved == (t == "all"), t
        torch.testing.assert_close(net(permute_objects(s, (2, 0, 1)), permute_objects(g, (2, 0, 1)), *args), out,
                                   rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(net(s, permute_objects(g, (1, 2, 0)), *args), out, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"policy.slot_tokens='objects'.*\['agents', 'all'\]"):
        BTPolicy(slot_tokens="objects")


@pytest.mark.parametrize("name", ["eit", "bt"])
@pytest.mark.parametrize("critic", [False, True])
def test_permutation_invariance_joint(name, critic):
    torch.manual_seed(0)
    net = factory(name).build_net(LAYOUT, critic=critic)
    s, g = slots(5), slots(5, seed=1)
    args = (torch.rand(5, 3) * 2 - 1,) if critic else ()
    out = net(s, g, *args)
    for perm in itertools.permutations(range(K)):
        out_p = net(permute_objects(s, perm), permute_objects(g, perm), *args)
        torch.testing.assert_close(out_p, out, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["eit", "bt"])
def test_permutation_invariance_goal_independent(name):
    """EIT by set attention, BT by Hungarian matching: permuting goal objects alone changes nothing."""
    torch.manual_seed(0)
    net = factory(name).build_net(LAYOUT, critic=False)
    s, g = slots(5), slots(5, seed=1)
    out = net(s, g)
    for perm in [(1, 0, 2), (2, 0, 1), (0, 2, 1)]:
        torch.testing.assert_close(net(s, permute_objects(g, perm)), out, rtol=1e-4, atol=1e-5)


def test_mlp_is_order_sensitive():
    """The unstructured baseline does see slot order (sanity check that the invariance tests can fail)."""
    torch.manual_seed(0)
    net = factory("mlp").build_net(LAYOUT, critic=False)
    s, g = slots(5), slots(5, seed=1)
    assert not torch.allclose(net(permute_objects(s, (1, 0, 2)), g), net(s, g), atol=1e-5)


def test_bt_matches_on_static_blocks_not_positions():
    """Goal = permuted current objects with new positions: BT's matching recovers the permutation."""
    torch.manual_seed(0)
    cur = torch.randn(8, K, LAYOUT.slot_dim)
    perm = torch.stack([torch.randperm(K) for _ in range(8)])  # goal object j = current object perm[j]
    goal = torch.gather(cur, 1, perm.unsqueeze(-1).expand_as(cur)).clone()
    blocks = goal.view(8, K, LAYOUT.num_blocks, -1)
    blocks[:, :, list(LAYOUT.position_blocks)] = 50 * torch.randn(8, K, len(LAYOUT.position_blocks), LAYOUT.block_dim)
    blocks[:, :, list(LAYOUT.static_blocks)] += 0.01 * torch.randn(8, K, len(LAYOUT.static_blocks), LAYOUT.block_dim)
    matched, p = match_goal_objects(cur, goal, LAYOUT.static_blocks, LAYOUT.num_blocks)
    # current object i is matched to the goal object that came from it
    inverse = torch.argsort(perm, dim=1)
    assert torch.equal(p, inverse)
    torch.testing.assert_close(matched, torch.gather(goal, 1, inverse.unsqueeze(-1).expand_as(goal)))


def test_bt_reads_goal_positions():
    torch.manual_seed(0)
    net = factory("bt").build_net(LAYOUT, critic=False)
    s, g = slots(4), slots(4, seed=1)
    g2 = g.clone().view(4, LAYOUT.num_slots, LAYOUT.num_blocks, -1)
    g2[:, list(LAYOUT.objects), LAYOUT.position_blocks[0]] += 1.0
    assert not torch.allclose(net(s, g2.view_as(g)), net(s, g), atol=1e-5)


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_bruteforce_matches_scipy(k):
    rng = np.random.default_rng(k)
    cost = torch.from_numpy(rng.random((64, k, k))).float()
    bf, sp = assign_bruteforce(cost), assign_scipy(cost)
    for b in range(64):
        r, c = linear_sum_assignment(cost[b].numpy())
        assert torch.equal(sp[b], torch.from_numpy(c))
    # unique optimum for continuous random costs: identical assignments, and each is a permutation
    assert torch.equal(bf, sp)
    assert torch.equal(bf.sort(-1).values, torch.arange(k).expand(64, k))


def test_hungarian_match_dispatch_and_shapes():
    rng = np.random.default_rng(0)
    cost = torch.from_numpy(rng.random((2, 3, 7, 7))).float()  # K=7 > brute-force limit: auto uses scipy
    auto = hungarian_match(cost)
    assert auto.shape == (2, 3, 7)
    totals = lambda p: torch.gather(cost, -1, p.unsqueeze(-1)).sum((-1, -2))  # noqa: E731
    torch.testing.assert_close(totals(auto), totals(hungarian_match(cost, "bruteforce")))
    with pytest.raises(ValueError, match="allowed values"):
        hungarian_match(cost, "greedy")
    with pytest.raises(ValueError, match=r"\[\*, K, K\]"):
        hungarian_match(torch.rand(3, 4, 5))


def test_matching_cost_is_euclidean_and_detached():
    a = torch.randn(4, 3, 6, requires_grad=True)
    b = torch.randn(4, 3, 6)
    c = matching_cost(a, b)
    torch.testing.assert_close(c, torch.cdist(a.detach(), b))
    assert not c.requires_grad


def test_bt_gradient_flows_to_goal_slots():
    torch.manual_seed(0)
    net = factory("bt").build_net(LAYOUT, critic=False)
    s, g = slots(3).requires_grad_(), slots(3, seed=1).requires_grad_()
    net(s, g).sum().backward()
    obj = list(LAYOUT.objects)
    assert g.grad[:, obj].abs().sum() > 0 and s.grad[:, obj].abs().sum() > 0
    assert g.grad[:, list(LAYOUT.background)].abs().sum() == 0


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
@pytest.mark.parametrize("deactivate_vmap", [True, False])
def test_td3_loss_twin_critics(name, deactivate_vmap):
    torch.manual_seed(0)
    f = factory(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loss = make_td3_loss(f, LAYOUT, deactivate_vmap=deactivate_vmap)
        params = loss.qvalue_network_params.flatten_keys()
        weights = [k for k in params.keys() if k.endswith("weight")]
        assert all(params[k].shape[0] == 2 for k in weights)
        assert any(not torch.allclose(params[k][0], params[k][1]) for k in weights)  # twins are distinct nets
        # only float weights in the parameter TensorDicts that TD3Loss vmaps and soft-updates
        assert all(p.is_floating_point() for p in params.values())
        out = loss(random_batch(LAYOUT, 16))
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_qvalue"])
    q_grads = [p.grad for p in loss.qvalue_network_params.values(True, True) if p.grad is not None]
    a_grads = [p.grad for p in loss.actor_network_params.values(True, True) if p.grad is not None]
    assert q_grads and a_grads
    assert all(torch.isfinite(g).all() for g in q_grads + a_grads)
    assert sum(g.abs().sum() for g in a_grads) > 0
    assert out["pred_value"].shape == (2, 16)


def test_layout_errors():
    unstructured = SlotLayout(num_slots=4, slot_dim=8, background=(0,), agent=(1,), objects=(2, 3))
    with pytest.raises(ValueError, match="block-structured"):
        BTPolicy(**SMALL).make_actor(unstructured)
    all_pos = SlotLayout(num_slots=4, slot_dim=8, objects=(2, 3), num_blocks=2, position_blocks=(0, 1))
    with pytest.raises(ValueError, match="static blocks"):
        BTPolicy(**SMALL).make_critic(all_pos)
    no_obj = SlotLayout(num_slots=2, slot_dim=8, objects=())
    for cls in (EITPolicy, MLPPolicy):
        with pytest.raises(ValueError, match="object slot"):
            cls().make_actor(no_obj)
    # EIT and MLP run on unstructured layouts
    assert EITPolicy(**SMALL).make_actor(unstructured).module(torch.randn(2, 4, 8), torch.randn(2, 4, 8)).shape == (2, 3)


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_input_errors(name):
    f = factory(name)
    actor, critic = f.make_actor(LAYOUT), f.make_critic(LAYOUT)
    n, d = LAYOUT.num_slots, LAYOUT.slot_dim
    with pytest.raises(ValueError, match=f"expects \\[\\*, {n}, {d}\\]"):
        actor.module(torch.randn(2, n + 1, d), torch.randn(2, n, d))
    with pytest.raises(ValueError, match="goal_slots"):
        actor.module(torch.randn(2, n, d), torch.randn(2, n, d + 1))
    with pytest.raises(ValueError, match="action"):
        critic.module(torch.randn(2, n, d), torch.randn(2, n, d), torch.randn(2, 4))
    with pytest.raises(ValueError, match="needs an action"):
        critic.module(torch.randn(2, n, d), torch.randn(2, n, d))


def test_factory_errors_and_specs():
    with pytest.raises(ValueError, match=r"allowed values are \['bt', 'eit', 'mlp'\]"):
        get_policy("transformer")
    with pytest.raises(ValueError, match="unknown option"):
        get_policy("eit", hidden=3)
    with pytest.raises(ValueError, match="matcher"):
        BTPolicy(matcher="greedy")
    with pytest.raises(ValueError, match=r"action_encoder='conv'.*\['linear', 'mlp'\]"):
        BTPolicy(action_encoder="conv")
    with pytest.raises(ValueError, match="divisible"):
        EITPolicy(embed_dim=10, num_heads=4).make_actor(LAYOUT)
    with pytest.raises(TypeError, match="SlotLayout"):
        EITPolicy().make_actor({"num_slots": 3})
    f = get_policy("bt", embed_dim=8, num_heads=2)
    assert isinstance(f, BTPolicy) and f.embed_dim == 8
    assert get_policy(f, mlp_hidden=16).mlp_hidden == 16
    assert make_actor(LAYOUT, "mlp", mlp_hidden=8).module.critic is False
    assert make_critic(LAYOUT, "mlp", mlp_hidden=8).module.critic is True


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
@pytest.mark.parametrize("scale", ["tiny", "paper"])
def test_hydra_configs(name, scale):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    conf = os.path.join(os.path.dirname(__file__), "..", "blockrl", "conf")
    with initialize_config_dir(config_dir=os.path.abspath(conf), version_base="1.3"):
        cfg = compose(overrides=[f"+scale={scale}", f"+policy={name}"])
    f = instantiate(cfg.policy)
    assert isinstance(f, PolicyFactory) and f.name == name
    if scale == "paper" and name != "mlp":
        assert (f.embed_dim, f.num_heads, f.mlp_hidden) == (64, 8, 256)
    actor = get_policy(cfg.policy).make_actor(LAYOUT)
    assert actor.module(slots(2), slots(2, seed=1)).shape == (2, 3)
    # a resolved plain dict (what a trainer keeps in its checkpoint config) works too
    from omegaconf import OmegaConf

    plain = OmegaConf.to_container(cfg.policy, resolve=True)
    assert get_policy(plain) == f


def test_scipy_matcher_refuses_vmap_with_a_clear_error():
    net = get_policy("bt", matcher="scipy", **SMALL).build_net(LAYOUT, critic=False)
    s, g = slots(2, 4), slots(2, 4, seed=1)
    with pytest.raises(RuntimeError, match="deactivate_vmap=True"):
        torch.func.vmap(net)(s, g)
    # outside vmap scipy and brute force agree
    bf = get_policy("bt", matcher="bruteforce", **SMALL).build_net(LAYOUT, critic=False)
    bf.load_state_dict(net.state_dict())
    torch.testing.assert_close(bf(s, g), net(s, g))


@pytest.mark.parametrize("name", ["eit", "bt", "mlp"])
def test_state_dict_round_trip_with_saved_layout(name):
    """What a checkpoint needs: the layout as a dict plus the weights rebuild the same network."""
    torch.manual_seed(0)
    f = factory(name)
    actor = f.make_actor(LAYOUT)
    rebuilt = f.make_actor(SlotLayout.from_dict(LAYOUT.to_dict()))
    rebuilt.load_state_dict(actor.state_dict())
    s, g = slots(3), slots(3, seed=1)
    torch.testing.assert_close(rebuilt.module(s, g), actor.module(s, g))


@pytest.mark.parametrize("num_keys", [1, 2, 4, 5])
def test_written_out_attention_matches_sdpa_values_and_gradients(num_keys, monkeypatch):
    """Few keys take the broadcast path; it must equal torch's SDPA, with any leading dims and under vmap."""
    import blockrl.policies.common as common

    torch.manual_seed(0)
    attn = common.MultiHeadAttention(16, 4)
    x = torch.randn(2, 3, 3, 16, requires_grad=True)
    c = torch.randn(2, 3, num_keys, 16, requires_grad=True)
    y = attn(x, c)
    gx, gc = torch.autograd.grad(y.square().sum(), (x, c))
    q = attn.q(x).unflatten(-1, (4, 4)).transpose(-3, -2)
    k, v = attn.kv(c).unflatten(-1, (8, 4)).transpose(-3, -2).chunk(2, dim=-3)
    reference = attn.out(torch.nn.functional.scaled_dot_product_attention(q, k, v).transpose(-3, -2).flatten(-2))
    rx, rc = torch.autograd.grad(reference.square().sum(), (x, c))
    assert torch.allclose(y, reference, atol=1e-5)
    assert torch.allclose(gx, rx, atol=1e-4) and torch.allclose(gc, rc, atol=1e-4)
    assert torch.allclose(torch.func.vmap(attn)(x, c), y, atol=1e-5)  # TD3Loss vmaps the twin critics
    monkeypatch.setattr(common, "SMALL_ATTENTION_KEYS", 0)  # every size through SDPA
    assert torch.allclose(attn(x, c), y, atol=1e-5)


def test_policy_bench_sizes_are_the_hydra_configs():
    """benchmarks/policy_bench.py reads its policy sizes from conf/scale/*.yaml through the composed config."""
    from pathlib import Path

    import yaml
    from policy_bench import ATTENTION_SIZES, SCALES, policy_config

    import blockrl

    conf = Path(blockrl.__file__).resolve().parent / "conf" / "scale"
    assert list(SCALES) == sorted(p.stem for p in conf.glob("*.yaml"))
    paper = yaml.safe_load((conf / "paper.yaml").read_text())["policy"]
    assert SCALES["paper"] == {k: paper[k] for k in ATTENTION_SIZES} == dict(embed_dim=64, num_heads=8,
                                                                           mlp_hidden=256, head_layers=3)
    assert SCALES["cpu"] == SCALES["small"]  # scale=cpu takes scale=small's policy sizes
    mlp = policy_config("mlp", "small")
    assert mlp["_target_"] == "blockrl.policies.MLPPolicy" and mlp["mlp_hidden"] == 256  # flat_mlp_hidden
    assert get_policy(policy_config("bt", "tiny")).embed_dim == 32
    with pytest.raises(KeyError):
        SCALES["huge"]

"""The attention actors can fit a goal-directed target from state-encoder slots (a quick supervised check).

Target: the mean over objects of ``tanh(5 (goal_i - pos_i))`` (xy), with the goal objects given in a random order,
so the network must pair each object with its own goal (BT by matching, EIT by cross-attention). A network that
ignores the goal cannot get below about half the target variance.
"""
import pytest
import torch

from blockrl.encoders.state import StateEncoder
from blockrl.policies import get_policy

torch.set_num_threads(1)


def batch(enc, b, gen):
    k = enc.num_objects
    pos = torch.rand(b, k, 3, generator=gen) * 0.3 - 0.15
    pos[..., 2] = 0.02
    fac = torch.stack(
        [torch.randint(3, (b, k), generator=gen), torch.randint(2, (b, k), generator=gen), torch.zeros(b, k, dtype=torch.long)],
        dim=-1,
    )
    fac[..., 2] = torch.stack([torch.randperm(9, generator=gen)[:k] for _ in range(b)])  # distinct colors
    ee = torch.rand(b, 3, generator=gen) * 0.3 - 0.15
    goal = torch.rand(b, k, 2, generator=gen) * 0.3 - 0.15
    perm = torch.stack([torch.randperm(k, generator=gen) for _ in range(b)]).unsqueeze(-1)
    s = enc.encode_state(pos, fac, ee)
    g = enc.encode_goal(
        torch.gather(goal, 1, perm.expand(-1, -1, 2)),
        torch.gather(fac, 1, perm.expand(-1, -1, 3)),
        torch.gather(pos, 1, perm.expand(-1, -1, 3)),
    )
    y = torch.cat([torch.tanh(5 * (goal - pos[..., :2])).mean(1), torch.zeros(b, 1)], dim=-1)
    return s, g, y


@pytest.mark.parametrize("name", ["eit", "bt"])
def test_actor_fits_goal_directed_target(name):
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    enc = StateEncoder(2)
    net = get_policy(name, embed_dim=32, num_heads=4, mlp_hidden=64, head_layers=2).build_net(enc.layout, critic=False)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    sv, gv, yv = batch(enc, 512, gen)
    base = (yv - yv.mean(0)).pow(2).mean()
    for _ in range(200):
        s, g, y = batch(enc, 32, gen)
        loss = (net(s, g) - y).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        ratio = (net(sv, gv) - yv).pow(2).mean() / base
    assert ratio < 0.15, f"{name} left {ratio:.3f} of the target variance"

"""Per-iteration learning diagnostics of ``blockrl-train`` (columns of ``train.csv`` and wandb).

Push is an exploration problem first: the critic can only learn what contact does from episodes in which the
object moved, and a saturated deterministic actor (``|a| -> 1``, tanh passing no gradient) drives the tip into a
corner and never touches anything again. These numbers show which of the two is failing in a flat run:

- ``explore/moved_share``: share of the collected episodes that moved some object by more than ``moved_m``;
- ``actor/mean_abs_action``, ``actor/saturated``: the deterministic actor on the collected states (mean |a| and
  the share of outputs beyond 0.99);
- ``critic/q_scripted`` - ``critic/q_actor`` = ``critic/q_gap``: the first critic's value of the
  :class:`~blockrl.envs.scripted.ScriptedPusher`'s actions against the actor's own on the same states. Its trend
  is what reads: in flat runs it fell steadily (the critic learning that approaching the object is bad), in a
  learning run it rose towards 0. It stays negative once the actor has learned, because the learned actor
  pushes faster than the half-speed script.

- ``actor/sens_obj``, ``actor/sens_obj_goal``, ``actor/sens_agent``: how much the deterministic actor's action
  moves with its inputs, ``sum_i |d a_i / d x|`` over the (normalised) position blocks of the current object
  slots, of the goal object slots, and over the whole current agent slot (mean per slot and state). A pusher has
  to follow where the object is: BT runs that never learned had ``sens_obj`` 0.13 where a learned EIT run had 5.1.
  With several objects, ``actor/sens_obj_<i>`` gives it per object slot ``i`` (1-based; position blocks of the
  current slot), so a run beside a distractor shows whether the actor follows the object it has to push.

- ``actor/cos_scripted_done_<i>``, ``critic/q_gap_done_<i>`` (several objects, ``encoder=state``): the same
  collected states with object ``i``'s goal moved onto the object, so that it is done and the pusher goes for
  another one; the cosine (xy) of the actor's action with the pusher's, and the critic's ``q_gap`` there. A policy
  warm-started from a 1-object run pushed object 1 and stood still once object 1 was done, while its critic
  preferred heading for object 2: these columns show that switch, or its absence.

The critic's TD error (``critic/td_error``, mean |Q - target| over the iteration's updates) is logged by the
trainer from ``TD3Loss.value_loss``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

MOVED_M = 0.02


def moved_share(data: TensorDictBase, moved_m: float = MOVED_M) -> float:
    """Share of the episodes in a collector batch ``[n_envs, T]`` that moved an object more than ``moved_m``
    (xy, from the episode's first position; :func:`blockrl.envs.task.moved_objects`, as the replay's
    ``moved_fraction`` uses it); episodes are cut at ``("next", "done")``."""
    from blockrl.envs.task import moved_objects

    start = data.get("achieved_goal")
    after = data.get(("next", "achieved_goal"))
    done = data.get(("next", "done")).reshape(data.shape)
    moved = []
    for env in range(data.shape[0]):
        begin = 0
        ends = torch.nonzero(done[env]).flatten().tolist() or [data.shape[1] - 1]
        for end in ends:
            moved.append(bool(moved_objects(start[env, begin:end + 1], after[env, begin:end + 1], moved_m)))
            begin = end + 1
    return sum(moved) / max(len(moved), 1)


def probe_states(data: TensorDictBase, max_states: int) -> TensorDictBase:
    """At most ``max_states`` states of a collector batch, evenly spaced (the probes' shared sample)."""
    flat = data.reshape(-1)
    if flat.numel() > max_states:
        flat = flat[torch.linspace(0, flat.numel() - 1, max_states).long()]
    return flat


@torch.no_grad()
def actor_critic_probe(loss, data: TensorDictBase, action_scale: float, normalizer=None, max_states: int = 256) -> dict:
    """Actor saturation and the critic's value of scripted against actor actions on ``data``'s states.

    ``loss`` is the run's :class:`~blockrl.cli.train.TD3HERLoss`; ``data`` a collector batch with the env's
    ground-truth keys (``object_pos``, ``desired_goal``, ``ee_pos``) beside the slots; ``normalizer`` the run's
    :class:`~blockrl.policies.normalizer.SlotNormalizer` when it normalises the networks' inputs.
    """
    from blockrl.envs.scripted import ScriptedPusher

    flat = probe_states(data, max_states)
    device = next(loss.parameters()).device
    obs = flat.select(*loss.actor_network.in_keys).to(device)
    if normalizer is not None:
        obs = normalizer.normalize(obs, loss.actor_network.in_keys)
    with loss.actor_network_params.to_module(loss.actor_network):
        actor_action = loss.actor_network(obs.clone(False)).get(loss.tensor_keys.action)
    scripted = ScriptedPusher(action_scale=action_scale)(
        flat.select("object_pos", "desired_goal", "ee_pos").to("cpu")).get("action")
    out = {"actor/mean_abs_action": actor_action.abs().mean().item(),
           "actor/saturated": (actor_action.abs() > 0.99).float().mean().item()}
    for name, action in (("actor", actor_action), ("scripted", scripted)):
        q = loss._detached_q(obs.clone(False).set(loss.tensor_keys.action, action.to(actor_action)))
        out[f"critic/q_{name}"] = q.mean().item()
    out["critic/q_gap"] = out["critic/q_scripted"] - out["critic/q_actor"]
    with torch.enable_grad(), loss.actor_network_params.to_module(loss.actor_network):
        out.update(input_sensitivity(loss.actor_network, obs))
    return out


@torch.no_grad()
def done_object_probe(loss, data: TensorDictBase, encoder, action_scale: float, normalizer=None,
                      max_states: int = 256) -> dict:
    """``actor/cos_scripted_done_<i>`` and ``critic/q_gap_done_<i>`` of the module docstring, for each object ``i``
    (1-based). ``encoder`` rebuilds the goal slots from the moved goals (``encode_goal``, as the state encoder
    has); ``data`` a collector batch with ``object_pos``, ``object_factors``, ``desired_goal`` and ``ee_pos``."""
    from blockrl.envs.scripted import ScriptedPusher

    flat = probe_states(data, max_states)
    pos, goal = flat.get("object_pos").float(), flat.get("desired_goal").float()
    device = next(loss.parameters()).device
    pusher = ScriptedPusher(action_scale=action_scale)
    out = {}
    for i in range(goal.shape[-2]):
        done_goal = goal.clone()
        done_goal[:, i] = pos[:, i, :2]
        td = flat.select("slots", "object_pos", "ee_pos").clone(False).set("desired_goal", done_goal)
        td.set("goal_slots", encoder.encode_goal(done_goal.to(device), flat.get("object_factors").to(device),
                                                 pos.to(device)).to(flat.get("goal_slots")))
        scripted = pusher(td.select(*pusher.in_keys).to("cpu")).get("action")
        obs = td.select(*loss.actor_network.in_keys).to(device)
        if normalizer is not None:
            obs = normalizer.normalize(obs, loss.actor_network.in_keys)
        with loss.actor_network_params.to_module(loss.actor_network):
            actor = loss.actor_network(obs.clone(False)).get(loss.tensor_keys.action)
        scripted = scripted.to(actor)
        cos = torch.nn.functional.cosine_similarity(actor[:, :2], scripted[:, :2], dim=-1)
        q = [loss._detached_q(obs.clone(False).set(loss.tensor_keys.action, a)).mean() for a in (scripted, actor)]
        out[f"actor/cos_scripted_done_{i + 1}"] = cos.mean().item()
        out[f"critic/q_gap_done_{i + 1}"] = (q[0] - q[1]).item()
    return out


def input_sensitivity(actor, obs: TensorDictBase) -> dict:
    """``actor/sens_*`` of the module docstring for a ``(slots, goal_slots) -> action`` TensorDictModule whose
    network carries its ``SlotLayout`` (``.layout``, as every blockrl policy network does; ``{}`` for a network
    without one); position blocks when the layout knows them, whole slots otherwise."""
    layout = getattr(actor.module, "layout", None)
    if layout is None:
        return {}
    s = obs.get("slots").detach().clone().requires_grad_(True)
    g = obs.get("goal_slots").detach().clone().requires_grad_(True)
    td = obs.select("slots", "goal_slots").clone(False).set("slots", s).set("goal_slots", g)
    action = actor(td).get("action")
    sens_s, sens_g = torch.zeros_like(s), torch.zeros_like(g)
    for i in range(action.shape[-1]):
        ds, dg = torch.autograd.grad(action[..., i].sum(), [s, g], retain_graph=i + 1 < action.shape[-1])
        sens_s += ds.abs()
        sens_g += dg.abs()
    dims = list(range(layout.slot_dim))
    if layout.num_blocks and layout.position_blocks:
        db = layout.block_dim
        dims = [b * db + j for b in layout.position_blocks for j in range(db)]
    per_slot = lambda sens, idx, cols: sens[..., list(idx), :][..., cols].sum(-1).mean().item() if idx else float("nan")
    out = {"actor/sens_obj": per_slot(sens_s, layout.objects, dims),
           "actor/sens_obj_goal": per_slot(sens_g, layout.objects, dims),
           "actor/sens_agent": per_slot(sens_s, layout.agent, list(range(layout.slot_dim)))}
    if len(layout.objects) > 1:  # which object the actor follows (e.g. the one to push, not a distractor)
        out.update({f"actor/sens_obj_{i + 1}": per_slot(sens_s, (slot,), dims)
                    for i, slot in enumerate(layout.objects)})
    return out


def relocate_away(ref_xy: torch.Tensor, low, high, clearance: float, generator: torch.Generator | None = None,
                  tries: int = 100) -> torch.Tensor:
    """``[B, 2]`` xy drawn uniformly in the box ``low``..``high``, each at least ``clearance`` from every point
    ``ref_xy [B, P, 2]`` of its row (resampled up to ``tries`` times; rows that never clear keep the last draw)."""
    low_t, high_t = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
    draw = lambda n: low_t + (high_t - low_t) * torch.rand(n, 2, generator=generator)
    xy = draw(ref_xy.shape[0])
    for _ in range(tries):
        bad = ((xy[:, None] - ref_xy).norm(dim=-1) < clearance).any(-1)
        if not bad.any():
            break
        xy[bad] = draw(int(bad.sum()))
    return xy


def critic_nuisance(loss, obs: TensorDictBase, object_slot: int, to_slot_xy, from_slot_xy, low, high,
                    clearance: float = 0.1, relocations: int = 8, random_actions: int = 16, normalizer=None,
                    generator: torch.Generator | None = None) -> dict:
    """How much the first critic moves with an object it should not care about.

    ``object_slot`` (state and goal slot together, the object left at its goal) is moved to ``relocations``
    random places in the box ``low``..``high`` at least ``clearance`` metres from the agent and every other
    object and goal, and the critic is read at the actor's own action. ``to_slot_xy`` / ``from_slot_xy`` map
    metres to the slot's position coordinates (xy, the first two of the position block) and back. Returns the
    mean over states of Q's std over those relocations (``q_std_relocated``) beside its std over random actions
    (``q_std_actions``) and over the states (``q_std_states``), and the cosine between ``dQ/da`` at the moved
    and the original place (``grad_cos_mean``, ``grad_cos_median``). A critic that has learned the object does
    not matter there has ``q_std_relocated`` near 0 and cosines near 1; the flat MLP critic of a 2-object state run
    beside a distractor read 5.5 against 0.87 over actions.
    """
    layout = loss.actor_network.module.layout
    agent, others = layout.agent[0], [o for o in layout.objects if o != object_slot]
    s, g = obs.get("slots"), obs.get("goal_slots")
    ref = torch.cat([from_slot_xy(s[:, [agent] + others, :2]), from_slot_xy(g[:, others, :2])], dim=1)

    def inputs(slots, goal_slots):
        td = obs.select("slots", "goal_slots").clone(False).set("slots", slots).set("goal_slots", goal_slots)
        return td if normalizer is None else normalizer.normalize(td, ["slots", "goal_slots"])

    def read(slots, goal_slots, action):
        td = inputs(slots, goal_slots)
        action = action.detach().clone().requires_grad_(True)
        q = loss._detached_q(td.set(loss.tensor_keys.action, action))
        (grad,) = torch.autograd.grad(q.sum(), [action])
        return q.detach(), grad

    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        action = loss.actor_network(inputs(s, g)).get(loss.tensor_keys.action)
    q0, g0 = read(s, g, action)
    qs, cos = [], []
    for _ in range(relocations):
        xy = to_slot_xy(relocate_away(ref, low, high, clearance, generator))
        s2, g2 = s.clone(), g.clone()
        s2[:, object_slot, :2] = xy
        g2[:, object_slot, :2] = xy
        q, grad = read(s2, g2, action)
        qs.append(q)
        cos.append(torch.nn.functional.cosine_similarity(grad, g0, dim=-1))
    qa = torch.stack([read(s, g, torch.rand(action.shape, generator=generator) * 2 - 1)[0]
                      for _ in range(random_actions)])
    cos = torch.stack(cos)
    return {"q_std_relocated": torch.stack(qs).std(0).mean().item(), "q_std_actions": qa.std(0).mean().item(),
            "q_std_states": q0.std().item(), "grad_cos_mean": cos.mean().item(),
            "grad_cos_median": cos.median().item(), "grad_norm": g0.norm(dim=-1).mean().item()}

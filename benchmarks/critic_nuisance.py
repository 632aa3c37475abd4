"""Does a run's critic move with an object it should ignore? Prints ONE JSON object.

    .venv/bin/python benchmarks/critic_nuisance.py --run runs/rl-state2-move1 --object 2

For ``encoder=state`` runs with 2+ objects (e.g. ``env.num_objects=2 env.moving_objects=1``, a distractor beside the
object to push): ``--states``
replay states are drawn from the run's saved replay, and the object slot ``--object`` (1-based; state and goal
together, so it stays at its goal) is moved to random places in the env's spawn region, at least
``--clearance`` metres from the tip and from every other object and goal. The JSON gives the mean over states of
the first critic's std over those places, at the actor's own action (``q_std_relocated``), beside its std over
uniform random actions (``q_std_actions``), and the cosine between its action gradients at the moved and the
original place (see ``blockrl.rl.diagnostics.critic_nuisance``). A distractor far from everything changes
what the policy will do only through the actor's input, so with ``policy.actor_objects`` hiding it from the actor,
any spread here is the critic's own.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch

from blockrl.encoders.state import StateEncoder
from blockrl.rl.checkpoint import resume_run
from blockrl.rl.diagnostics import critic_nuisance
from blockrl.rl.run import make_run
from blockrl.utils.io import load_checkpoint
from offline_replay_td3 import run_config  # benchmarks/, beside this script
from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a finished or stopped blockrl-train run directory")
    ap.add_argument("--object", type=int, default=None, help="1-based object slot to move (default: the last)")
    ap.add_argument("--states", type=int, default=512)
    ap.add_argument("--relocations", type=int, default=8)
    ap.add_argument("--clearance", type=float, default=0.1, help="metres from the tip and every other object/goal")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    library_logs_to_stderr()
    torch.set_num_threads(1)
    run = Path(args.run)
    if not (run / "checkpoint.pt").exists():
        raise SystemExit(f"--run {run}: no blockrl-train checkpoint.pt there")
    ckpt = load_checkpoint(run / "checkpoint.pt")
    cfg = run_config(ckpt["config"])
    cfg["rl"].update(num_envs=1)
    source = make_run(cfg, run)
    resume_run(source)  # the run's networks, normaliser and replay; nothing is written
    source.env.close()
    torch.set_num_threads(1)  # TorchRL's batched envs change torch's thread count when they stop
    enc = source.encoder
    if not isinstance(enc, StateEncoder) or enc.num_objects < 2:
        raise SystemExit(f"--run {run}: needs an encoder=state run with 2+ objects")
    k = enc.num_objects
    obj = k if args.object is None else args.object
    if not 1 <= obj <= k:
        raise SystemExit(f"--object {obj}: the run has objects 1..{k}")
    gen = torch.Generator().manual_seed(args.seed)
    episodes = source.buffer.storage.get(torch.arange(len(source.buffer.storage))).reshape(-1)
    obs = episodes[torch.randint(0, episodes.shape[0], (args.states,), generator=gen)].select("slots", "goal_slots")
    center, scale = enc.position_center[:2], enc.position_scale
    env = cfg["env"]
    low, high = (env["spawn_x"][0], env["spawn_y"][0]), (env["spawn_x"][1], env["spawn_y"][1])
    out = critic_nuisance(source.loss, obs, source.layout.objects[obj - 1], lambda m: (m - center) * scale,
                          lambda x: x / scale + center, low, high, clearance=args.clearance,
                          relocations=args.relocations, normalizer=source.normalizer, generator=gen)
    print(json.dumps({"benchmark": "critic_nuisance", "machine": machine_info(), "run": str(run),
                      "frames": ckpt["state"]["frames"], "object": obj, "states": args.states,
                      "policy": {k_: v for k_, v in cfg["policy"].items() if k_ != "_target_"}, **out}))


if __name__ == "__main__":
    main()

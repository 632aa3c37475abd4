"""Offline TD3 on a finished run's replay: which network learns to push from the same good data? Prints ONE JSON.

    .venv/bin/python benchmarks/offline_replay_td3.py --run runs/eit-k1 --policy bt --updates 5000
    .venv/bin/python benchmarks/offline_replay_td3.py --run runs/eit-k1 --policy bt --critic eit

Fresh actor and critics of ``--policy`` (sizes from the run's own policy config) are trained with the run's TD3 +
HER settings on its saved replay buffer and slot normaliser, with no collection, and the deterministic actor is
evaluated every ``--eval-every`` updates. Online, a policy that never learns cannot be told apart from one that
never collects a push; offline, every network sees the same transitions (the source run's, pushes included), so
a flat curve here is the networks' own failure. ``--critic`` pairs the BT actor with another critic network
(``policy.critic``), which tells an actor failure from a critic failure.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch

from blockrl.policies.factory import BT_CRITICS, POLICIES
from blockrl.cli.train import Trainer
from blockrl.utils.io import load_checkpoint
from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info

SIZE_KEYS = ("embed_dim", "num_heads", "mlp_hidden", "head_layers")


def policy_config(source: dict, name: str, critic: str | None) -> dict:
    """``name``'s policy config with the source run's network sizes (where ``name`` has them)."""
    cls = POLICIES[name]
    cfg = {"_target_": f"blockrl.policies.{cls.__name__}"}
    allowed = set(cls.__dataclass_fields__)
    cfg.update({k: v for k, v in source.items() if k in SIZE_KEYS and k in allowed})
    if critic is not None:
        if "critic" not in allowed:
            raise ValueError(f"--critic applies to policies with a policy.critic option (bt); not to {name}")
        cfg["critic"] = critic
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="a blockrl-train run directory (checkpoint.pt and its replay)")
    ap.add_argument("--policy", default="bt", choices=sorted(POLICIES))
    ap.add_argument("--critic", default=None, choices=BT_CRITICS, help="policy.critic for --policy bt")
    ap.add_argument("--updates", type=int, default=5000)
    ap.add_argument("--eval-every", type=int, default=1000)
    ap.add_argument("--eval-episodes", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    library_logs_to_stderr()  # stdout carries the one JSON object only
    if args.updates < 1 or args.eval_every < 1:
        ap.error("--updates and --eval-every must be >= 1")
    torch.set_num_threads(args.threads)

    run = Path(args.run)
    if not (run / "checkpoint.pt").exists():
        raise SystemExit(f"--run {run}: no blockrl-train checkpoint.pt there")
    ckpt = load_checkpoint(run / "checkpoint.pt")
    cfg = copy.deepcopy(ckpt["config"])
    cfg["policy"] = policy_config(cfg["policy"], args.policy, args.critic)
    cfg["seed"] = args.seed
    cfg["rl"].update(num_envs=1, eval_episodes=args.eval_episodes)
    trainer = Trainer(cfg, run / f"offline-{args.policy}")  # never saved: out is only a name here
    replay = load_checkpoint(run / ckpt["replay_file"])
    trainer.buffer.load_state_dict(replay["buffer"])
    if trainer.normalizer is not None:
        trainer.normalizer.load_state_dict(ckpt["normalizer"])

    curve, t0 = [], time.time()
    for u in range(1, args.updates + 1):
        out = trainer.update()
        if u % args.eval_every == 0 or u == args.updates:
            m = trainer.evaluate()
            curve.append({"updates": u, "success_rate": m["success_rate"], "avg_obj_dist": m["avg_obj_dist"],
                          "q_pred": float(out["q_pred"]), "td_error": float(out["critic/td_error"]),
                          "minutes": round((time.time() - t0) / 60, 2)})
            print(json.dumps(curve[-1]), file=sys.stderr, flush=True)  # progress; stdout: one JSON
    print(json.dumps({"benchmark": "offline_replay_td3", "machine": machine_info(), "run": str(run),
                      "source_frames": ckpt["state"]["frames"],
                      "replay_transitions": len(trainer.buffer), "policy": cfg["policy"], "seed": args.seed,
                      "updates": args.updates, "best_success": max(c["success_rate"] for c in curve),
                      "curve": curve}))


if __name__ == "__main__":
    main()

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
from blockrl.rl.envs import per_objects
from blockrl.rl.hooks import EvalHook
from blockrl.rl.run import make_run
from blockrl.utils.io import load_checkpoint
from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info

SIZE_KEYS = ("embed_dim", "num_heads", "mlp_hidden", "head_layers", "num_layers")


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


def default_rl() -> dict:
    """The ``rl`` section of ``conf/train.yaml`` as composed now (``encoder=state``)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(Path(blockrl.__file__).parent / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["out=unused", "encoder=state"])
    return OmegaConf.to_container(cfg.rl, resolve=True)


def run_config(config: dict) -> dict:
    """A ``blockrl-train`` checkpoint's config as :func:`blockrl.rl.run.make_run` reads it now.

    Runs written before the env owned the horizon and the success radius kept them as ``rl.horizon`` (which
    overrode the env's) and ``rl.success_radius``: they move to ``env.horizon`` / ``env.success_radius``. ``rl``
    keys added since the run take today's defaults (named on stderr)."""
    cfg = copy.deepcopy(config)
    rl, env = cfg["rl"], cfg.setdefault("env", {})
    horizon = rl.pop("horizon", None)
    if horizon is not None:
        env["horizon"] = int(per_objects(horizon, int(env.get("num_objects", 1)), "rl.horizon"))
    if "success_radius" in rl:
        env["success_radius"] = float(rl.pop("success_radius"))
    missing = {k: v for k, v in default_rl().items() if k not in rl}
    if missing:
        print(f"[{Path(sys.argv[0]).stem}] rl keys the run predates, at today's defaults: {missing}", file=sys.stderr)
        rl.update(missing)
    return cfg


def offline_run(run: Path, args):
    """``(RLRun of fresh --policy networks on the run's replay and normaliser, the source checkpoint)``."""
    ckpt = load_checkpoint(run / "checkpoint.pt")
    cfg = run_config(ckpt["config"])
    cfg["policy"] = policy_config(cfg["policy"], args.policy, args.critic)
    cfg["seed"] = args.seed
    cfg["rl"].update(num_envs=1, eval_episodes=args.eval_episodes)
    offline = make_run(cfg, run / f"offline-{args.policy}")  # writes nothing: out is only a name here
    replay = load_checkpoint(run / ckpt["replay_file"])
    offline.buffer.load_state_dict(replay["buffer"])
    if offline.normalizer is not None:
        offline.normalizer.load_state_dict(ckpt["normalizer"])
    return offline, ckpt


def train_offline(offline, args) -> list[dict]:
    """``--updates`` TD3 updates, the deterministic actor evaluated every ``--eval-every`` and after the last."""
    rl = offline.rl
    evaluation = EvalHook(0, rl["eval_episodes"], rl["eval_envs"], offline.task.frames)
    curve, t0 = [], time.time()
    try:
        for u in range(1, args.updates + 1):
            out = offline.updater.step()
            if u % args.eval_every == 0 or u == args.updates:
                m = evaluation.evaluate(offline)
                torch.set_num_threads(args.threads)  # TorchRL's batched envs change it when they start or stop
                curve.append({"updates": u, "success_rate": m["success_rate"], "avg_obj_dist": m["avg_obj_dist"],
                              "q_pred": float(out["q_pred"]), "td_error": float(out["critic/td_error"]),
                              "minutes": round((time.time() - t0) / 60, 2)})
                print(json.dumps(curve[-1]), file=sys.stderr, flush=True)  # progress; stdout: one JSON
    finally:
        evaluation.close()
        offline.env.close()
        torch.set_num_threads(args.threads)
    return curve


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
    offline, ckpt = offline_run(run, args)
    torch.set_num_threads(args.threads)  # TorchRL's batched envs change torch's thread count when they start
    curve = train_offline(offline, args)
    print(json.dumps({"benchmark": "offline_replay_td3", "machine": machine_info(), "run": str(run),
                      "source_frames": ckpt["state"]["frames"],
                      "replay_transitions": len(offline.buffer), "policy": offline.cfg["policy"],
                      "seed": args.seed, "updates": args.updates,
                      "best_success": max(c["success_rate"] for c in curve), "curve": curve}))


if __name__ == "__main__":
    main()

"""Learning benchmark: TD3 + HER with ``encoder=state`` on K-object push, EIT vs BT; prints ONE JSON object.

    nice -n 10 .venv/bin/python benchmarks/learning_state_push.py --out runs/bench-learning --minutes 80

Each policy is a normal ``blockrl-train`` run (``OUT/<policy>``: checkpoint, train.csv, metrics.json; resumable)
launched in its own process with one torch thread, side by side. A run stops at ``--frames``, when an evaluation
reaches ``--target`` success (``rl.stop_success``), or at ``--minutes`` (``rl.max_minutes``). The JSON reports,
per policy: the evaluation success rate (deterministic actor, ``rl.eval_episodes`` goals on the ID/train split)
at every evaluation and at each multiple of 10k env steps (the last evaluation at or before it), and the env
steps and minutes at which the target was first reached (``null`` if not reached).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path


def read_evals(csv_path: Path) -> list[dict]:
    if not csv_path.exists():
        return []
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        v = r.get("eval/success_rate")
        if v not in (None, "", "nan"):
            out.append({"frames": int(float(r["frames"])), "minutes": round(float(r["minutes"]), 2),
                        "success_rate": float(v), "avg_obj_dist": float(r.get("eval/avg_obj_dist") or "nan")})
    return out


def summarize(evals: list[dict], target: float) -> dict:
    hit = next((e for e in evals if e["success_rate"] >= target), None)
    per10k = {}
    if evals:
        for k in range(1, math.floor(evals[-1]["frames"] / 10_000) + 1):
            before = [e for e in evals if e["frames"] <= k * 10_000]
            if before:
                per10k[str(k * 10_000)] = before[-1]["success_rate"]
    return {"success_per_10k": per10k, "evals": evals,
            "final_success": evals[-1]["success_rate"] if evals else None,
            "best_success": max((e["success_rate"] for e in evals), default=None),
            "frames_to_target": hit["frames"] if hit else None,
            "minutes_to_target": hit["minutes"] if hit else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/bench-learning")
    ap.add_argument("--policies", default="eit,bt")
    ap.add_argument("--num-objects", type=int, default=1)
    ap.add_argument("--frames", type=int, default=200_000)
    ap.add_argument("--minutes", type=float, default=80.0)
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--scale", default="small")
    ap.add_argument("--resume", action="store_true", help="continue the runs already in --out")
    ap.add_argument("--summarize", action="store_true",
                    help="launch nothing: print the JSON of the runs already in --out (e.g. ones still going)")
    ap.add_argument("overrides", nargs="*", help="extra blockrl-train overrides, e.g. rl.batch_size=256")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    procs = {}
    t0 = time.time()
    for pol in ([] if args.summarize else args.policies.split(",")):
        cmd = [sys.executable, "-m", "blockrl.train.train", "encoder=state", f"policy={pol}",
               f"env.num_objects={args.num_objects}", f"scale={args.scale}", f"frames={args.frames}",
               f"out={out / pol}", f"rl.stop_success={args.target}", f"rl.max_minutes={args.minutes}",
               "wandb=false", "progress=false", "threads=1", f"resume={str(args.resume).lower()}", *args.overrides]
        log = open(out / f"{pol}.log", "w")
        procs[pol] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), log, cmd)
    codes = {}
    for pol, (p, log, _) in procs.items():
        codes[pol] = p.wait()
        log.close()
    result = {"benchmark": "learning_state_push", "num_objects": args.num_objects, "target": args.target,
              "scale": args.scale, "overrides": args.overrides,
              "wall_minutes": None if args.summarize else round((time.time() - t0) / 60, 2)}
    for pol in args.policies.split(","):
        metrics_path = out / pol / "metrics.json"
        metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
        result[pol] = {**summarize(read_evals(out / pol / "train.csv"), args.target),
                       "frames": metrics.get("frames"), "minutes": metrics.get("minutes"),
                       "status": metrics.get("status"), "exit_code": codes.get(pol),
                       "command": " ".join(procs[pol][2]) if pol in procs else None}
    if not args.summarize:
        (out / "learning_state_push.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))


if __name__ == "__main__":
    main()

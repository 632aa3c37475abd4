"""Learning benchmark: TD3 + HER with ``encoder=state`` on K-object push (MLP, EIT, BT at 1 object; EIT, BT at
2 objects by default); prints ONE JSON object.

    nice -n 10 .venv/bin/python benchmarks/learning_state_push.py --out runs/bench-learning --minutes 80
    nice -n 10 .venv/bin/python benchmarks/learning_state_push.py --out runs/bench-learning --minutes 80 --resume
    .venv/bin/python benchmarks/learning_state_push.py --tasks mlp:1 --minutes 30 --out runs/bench-mlp
    .venv/bin/python benchmarks/learning_state_push.py --tasks eit:2:critic_form=per_object rl.reward_scale=10.24

Each task is a normal ``blockrl-train`` run (``OUT/<policy>-k<objects>[-<key>-<value>...]``: checkpoint, train.csv,
metrics.json; ``POLICY:OBJECTS:KEY=VALUE`` adds ``policy.KEY=VALUE`` to that run only, trailing overrides go to all)
in its own process with one torch thread, ``--jobs`` of them side by side. As ``blockrl-train`` does, the benchmark
refuses a task folder that already holds a run unless ``--resume`` (continue the runs with a ``checkpoint.pt``; one
that stopped before its first checkpoint starts again) or ``--overwrite`` (replace them) says what to do, and it
refuses before launching anything. A run stops at ``--frames`` (default: the scale's), when an evaluation reaches
``--target`` success (``rl.stop_success``; default 0.9 for 1 object and 0.7 for 2 or more), or at ``--minutes``
(``rl.max_minutes``). The JSON reports,
per task: the evaluation success rate (deterministic actor, ``rl.eval_episodes`` goals on the ID/train split)
at every evaluation and at each multiple of 10k env steps (the last evaluation at or before it), the env steps
and minutes at which the target was first reached (``null`` if not reached), the same for each of the success
levels 0.5, 0.7, 0.8 and 0.9 (``to_level``), and the last three evaluations (``last_three``: does it stay?).

``--hold-frames N``: a run that reaches the target trains on for N more env steps (a ``resume=true`` of it
without the stop), and the JSON adds the evaluations after the first hit (``after_target``: their count, min and
mean), which is what "reaches the target and stays there" is measured by.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

from blockrl.utils.io import run_tool
from blockrl.utils.machine import machine_info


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


LEVELS = (0.5, 0.7, 0.8, 0.9)  # success levels whose first frames and minutes every task reports


def first_at(evals: list[dict], level: float) -> dict | None:
    """The first evaluation at or above ``level``: its frames and minutes (None: never reached)."""
    hit = next((e for e in evals if e["success_rate"] >= level), None)
    return {"frames": hit["frames"], "minutes": hit["minutes"]} if hit else None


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
            "minutes_to_target": hit["minutes"] if hit else None,
            "to_level": {str(level): first_at(evals, level) for level in LEVELS},
            "last_three": [e["success_rate"] for e in evals[-3:]],
            "after_target": after_target(evals, hit)}


def after_target(evals: list[dict], hit: dict | None) -> dict | None:
    """The evaluations after the first one at the target: does the policy stay there?"""
    if hit is None:
        return None
    later = [e["success_rate"] for e in evals if e["frames"] > hit["frames"]]
    return {"evals": len(later), "min_success": min(later, default=None),
            "mean_success": round(sum(later) / len(later), 4) if later else None}


def hold_command(run: Path, command: list[str], hold_frames: int) -> list[str] | None:
    """The resume that trains a run ``hold_frames`` past the evaluation that stopped it at the target."""
    metrics = json.loads((run / "metrics.json").read_text()) if (run / "metrics.json").exists() else {}
    if hold_frames <= 0 or not str(metrics.get("status", "")).startswith("reached"):
        return None
    keep = [c for c in command if not c.startswith(("rl.stop_success=", "frames=", "resume=", "overwrite="))]
    return [*keep, f"frames={int(metrics['frames']) + hold_frames}", "rl.stop_success=null", "resume=true"]


class Task(NamedTuple):
    """One run of the benchmark: a policy, an object count and ``policy.*`` options (``key=value``)."""
    policy: str
    objects: int
    options: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The run's folder under ``--out`` and its key in the JSON, e.g. ``eit-k2-critic_form-per_object``: no
        ``=`` or brackets, which Hydra's ``out=`` override would not parse."""
        return re.sub(r"[^A-Za-z0-9_.-]+", "-", "-".join([self.policy, f"k{self.objects}", *self.options])).strip("-")


def parse_tasks(spec: str) -> list[Task]:
    """``"mlp:1,eit:2:critic_form=per_object"`` -> ``[Task("mlp", 1), Task("eit", 2, ("critic_form=per_object",))]``;
    options after the object count become ``policy.KEY=VALUE`` overrides of that run only."""
    tasks = []
    for item in spec.split(","):
        parts = item.strip().split(":")
        pol, k, options = parts[0], parts[1] if len(parts) > 1 else "", parts[2:]
        if pol not in ("mlp", "eit", "bt") or not k.isdigit() or int(k) < 1 or \
                not all("=" in o and not o.startswith("=") for o in options):
            raise SystemExit(f"--tasks item {item!r}: expected POLICY:OBJECTS[:KEY=VALUE...] with POLICY in "
                             "mlp, eit, bt")
        tasks.append(Task(pol, int(k), tuple(options)))
    return tasks


def start_flags(run: Path, resume: bool, overwrite: bool) -> list[str] | None:
    """The ``blockrl-train`` flags that start task folder ``run`` as asked, or None where none may: a folder that
    holds a run is only written with ``resume=true`` (it has a ``checkpoint.pt``) or ``overwrite=true``."""
    if resume and (run / "checkpoint.pt").is_file():
        return ["resume=true"]
    if run_tool(run) is None:
        return []
    return ["overwrite=true"] if resume or overwrite else None  # resume: no checkpoint to continue, start again


def train_commands(args, out: Path, tasks: list[Task], target: dict) -> dict[Task, list[str]]:
    """Each task's ``blockrl-train`` command; exits naming the task folders it may not write into."""
    commands, refused = {}, []
    for t in tasks:
        flags = start_flags(out / t.name, args.resume, args.overwrite)
        if flags is None:
            refused.append(str(out / t.name))
        frames = [f"frames={args.frames}"] if args.frames else []
        commands[t] = [
            sys.executable, "-m", "blockrl.cli.train", "encoder=state", f"policy={t.policy}",
            f"env.num_objects={t.objects}", f"scale={args.scale}", *frames, f"out={out / t.name}",
            f"rl.stop_success={target[t]}", f"rl.max_minutes={args.minutes}", "wandb=false", "progress=false",
            "threads=1", *(flags or []), *(f"policy.{o}" for o in t.options), *args.overrides]
    if refused and not args.summarize:
        raise SystemExit(f"{', '.join(refused)}: already hold{'s' if len(refused) == 1 else ''} a blockrl-train "
                         "run; pass --resume to continue, --overwrite to replace, or choose another --out")
    return commands


def launch(tasks: list[Task], commands: dict, out: Path, jobs: int, hold_frames: int) -> dict[Task, int]:
    """Run the commands, ``jobs`` at a time (each logging to ``OUT/<task>.log``); a run that stopped at its target
    is resumed for ``hold_frames`` more (its entry in ``commands`` becomes that resume). Returns the exit codes."""
    codes, running, pending = {}, {}, [(task, commands[task], "w") for task in tasks]
    while pending or running:
        while pending and len(running) < max(1, jobs):
            task, command, mode = pending.pop(0)
            log = open(out / f"{task.name}.log", mode)
            running[task] = (subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT), log)
        time.sleep(0.5)
        for task, (proc, log) in list(running.items()):
            if proc.poll() is not None:
                codes[task] = proc.returncode
                log.close()
                del running[task]
                hold = hold_command(out / task.name, commands[task], hold_frames)
                if proc.returncode == 0 and hold is not None:
                    commands[task] = hold  # reported as the command that continues the run
                    pending.append((task, hold, "a"))
    return codes


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/bench-learning")
    ap.add_argument("--tasks", default="mlp:1,eit:1,bt:1,eit:2,bt:2",
                    help="POLICY:OBJECTS[:KEY=VALUE...] runs (options: policy.KEY=VALUE for that run), each in "
                         "OUT/POLICY-kOBJECTS[-KEY-VALUE...]")
    ap.add_argument("--jobs", type=int, default=2, help="runs side by side (one torch thread each)")
    ap.add_argument("--frames", type=int, default=None, help="env steps per run (default: the scale's frames)")
    ap.add_argument("--minutes", type=float, default=80.0)
    ap.add_argument("--target", type=float, default=None, help="success to reach (default 0.9 for 1 object, 0.7 "
                                                                 "for more)")
    ap.add_argument("--hold-frames", type=int, default=0,
                    help="after a run reaches the target, train it on for this many env steps (0: stop there)")
    ap.add_argument("--scale", default="small")
    ap.add_argument("--resume", action="store_true",
                    help="continue the runs already in --out (a run without a checkpoint.pt starts again)")
    ap.add_argument("--overwrite", action="store_true", help="replace the runs already in --out")
    ap.add_argument("--summarize", action="store_true",
                    help="launch nothing: print the JSON of the runs already in --out (e.g. ones still going)")
    ap.add_argument("overrides", nargs="*", help="extra blockrl-train overrides, e.g. rl.batch_size=256")
    args = ap.parse_args(argv)
    if args.resume and args.overwrite:
        ap.error("--resume and --overwrite: choose one (continue the runs, or replace them)")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = Path(args.out)
    tasks = parse_tasks(args.tasks)
    target = {t: args.target if args.target is not None else (0.9 if t.objects == 1 else 0.7) for t in tasks}
    commands = train_commands(args, out, tasks, target)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    codes = {} if args.summarize else launch(tasks, commands, out, args.jobs, args.hold_frames)
    result = {"benchmark": "learning_state_push", "machine": machine_info(), "scale": args.scale,
              "overrides": args.overrides,
              "wall_minutes": None if args.summarize else round((time.time() - t0) / 60, 2)}
    for t in tasks:
        run = out / t.name
        metrics = json.loads((run / "metrics.json").read_text()) if (run / "metrics.json").exists() else {}
        result[t.name] = {
            "policy": t.policy, "num_objects": t.objects, "policy_options": list(t.options), "target": target[t],
            **summarize(read_evals(run / "train.csv"), target[t]),
            "frames": metrics.get("frames"), "minutes": metrics.get("minutes"), "status": metrics.get("status"),
            "exit_code": codes.get(t), "command": "python -m " + " ".join(commands[t][2:])}
    if not args.summarize:
        (out / "learning_state_push.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()

"""RL throughput: TD3 updates/s (MLP, EIT, BT) against a plain PyTorch TD3 step and this CPU's matmul peak, HER
sampling time, collection steps/s through the image encoder; prints ONE JSON object.

    .venv/bin/python benchmarks/rl_throughput.py [--batch-size 512] [--num-objects 2] [--scale small]
    .venv/bin/python benchmarks/rl_throughput.py --scale tiny --batch-size 32 --updates 2 --policies mlp \
        --skip-collection --peak-size 512          # a smoke run of a few seconds

- ``updates``: one ``blockrl-train`` gradient step (``run.updater.step()`` of :func:`blockrl.rl.run.make_run`: HER
  sample from a filled buffer of ``encoder=state`` latents, critic step on both twins, actor step + soft target
  update every 2nd step) at ``--batch-size``, actor + critic of each policy at ``--scale`` sizes;
  ``ms_per_update`` is wall-clock, ``cpu_s_per_update`` the process's CPU time, robust to other jobs sharing the
  machine (wall-clock rates are not).
- ``flops_per_update``: its floating-point operations counted by ``torch.utils.flop_counter.FlopCounterMode``
  (matmuls and attention, forward and backward; mean of a critic-only and a critic + actor step), also as
  ``gflop_per_update``; ``gflops_reached`` is that work over the update's CPU time.
- ``matmul_peak_gflops``: this CPU's float32 rate on ONE thread, measured in the same run on a large square matmul
  (``--peak-size``, best of 3, CPU time); ``floor_ratio`` = an update's CPU time / (``flops_per_update`` / peak):
  how many times slower than its bare arithmetic at peak the update runs (1 would be no overhead at all). CPU
  seconds are thread-seconds, so the ratio compares alike whatever ``--threads`` is.
- ``plain_td3``: the same TD3 step written in plain PyTorch on MLPs of the MLP policy's sizes, timed in the same
  run; each policy's ``cpu_ratio_to_plain_td3`` is its update's CPU time over this yardstick's.
- ``her_sample``: ``HERReplayBuffer.sample(batch)`` alone (ms per batch).
- ``fp32_matmul``: the float32 rate on a matmul of the attention policies' shape (``[batch * 3 tokens, embed] x
  [embed, mlp_hidden]``); ``arithmetic_floor_ms`` = ``gflop_per_update`` at that rate (small matmuls reach less
  than the peak, so this floor is the one the update's own shapes allow).
- ``--policies`` entries may carry policy options after colons, e.g. ``bt:slot_tokens=all``
  (``policy.slot_tokens=all``). ``--compile`` also builds each policy's run with ``rl.compile=true`` (the networks
  under ``torch.compile``) and times both in alternating rounds in one process (so load hits both alike): the
  policy's ``compiled`` entry has its times, ``floor_ratio``, ``cpu_speedup`` over eager, and ``compile_s``, the
  wall time of its first steps, compilation included. Every time is a median over 5 rounds.
- ``collection``: env steps/s of ``Collector`` over ``SerialEnv(n)`` of the rendering ``FrankaPushEnv`` (3 views)
  with the frozen image encoder (a randomly initialised block-slot SceneModel at ``--encoder-scale``) as the
  ``EncoderTransform``, the EIT actor with exploration noise as the policy; and the same env without encoder.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import warnings

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch

from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info, matmul_peak


def _compose(overrides):
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    conf = str(Path(blockrl.__file__).parent / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        return compose("train", overrides=overrides)


def _timed(fn, n):
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n, (time.process_time() - c) / n


def _filled_run(policy: str, args, compiled: bool):
    """A ``blockrl-train`` run of ``policy`` (``NAME:KEY=VALUE...``) with 16 random-action episodes in its replay."""
    from omegaconf import OmegaConf

    from blockrl.rl.run import make_run

    name, *options = policy.split(":")
    cfg = OmegaConf.to_container(_compose([
        "encoder=state", f"policy={name}", f"env.num_objects={args.num_objects}", f"scale={args.scale}",
        "out=/tmp/blockrl-rl-throughput", f"rl.batch_size={args.batch_size}", "rl.num_envs=4", "wandb=false",
        "device=cpu", f"rl.compile={str(compiled).lower()}", *(f"policy.{o}" for o in options)]), resolve=True)
    threads = torch.get_num_threads()
    run = make_run(cfg, "/tmp/blockrl-rl-throughput")  # writes nothing: no training loop, no checkpoint
    torch.set_num_threads(threads)  # TorchRL's batched envs change torch's thread count when they start or stop
    while run.buffer.num_episodes < 16:
        run.buffer.extend(run.env.rollout(run.task.horizon, break_when_any_done=False))
        run.buffer.assembler.reset()
    run.env.close()
    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    for _ in range(int(run.rl["policy_delay"])):  # both step kinds once: compiles every graph when rl.compile is on
        run.updater.step()
    return run, time.perf_counter() - t0


def _interleaved(steps: dict, n: int, rounds: int = 5) -> dict:
    """Median (wall, cpu) seconds per call of each step, timed in alternating rounds so load hits all alike."""
    times = {k: [] for k in steps}
    for _ in range(rounds):
        for k, fn in steps.items():
            times[k].append(_timed(fn, max(1, n // rounds)))
    return {k: tuple(statistics.median(t[i] for t in v) for i in (0, 1)) for k, v in times.items()}


def update_rates(policy, args) -> dict:
    run, _ = _filled_run(policy, args, compiled=False)
    flops = update_flops(run)
    steps = {"eager": run.updater.step}
    if args.compile:
        compiled, compile_s = _filled_run(policy, args, compiled=True)
        steps["compiled"] = compiled.updater.step
    timed = _interleaved(steps, args.updates)
    wall, cpu = timed["eager"]
    s_wall, s_cpu = _timed(lambda: run.buffer.sample(args.batch_size), 20)
    row = {"policy": policy, "updates_per_s": 1 / wall, "ms_per_update": 1000 * wall,
           "cpu_s_per_update": cpu, "flops_per_update": flops, "gflop_per_update": flops / 1e9,
           "gflops_reached": flops / cpu / 1e9,
           "her_sample_ms": 1000 * s_wall, "her_sample_cpu_ms": 1000 * s_cpu,
           "actor_params": sum(p.numel() for p in run.actor.parameters()),
           "slots": [run.layout.num_slots, run.layout.slot_dim]}
    if args.compile:
        c_wall, c_cpu = timed["compiled"]
        row["compiled"] = {"ms_per_update": 1000 * c_wall, "cpu_s_per_update": c_cpu, "compile_s": compile_s,
                           "cpu_speedup": cpu / c_cpu}
    return row


def update_flops(run) -> float:
    """Floating-point operations of one TD3 update (mean of a critic-only and a critic + actor step)."""
    from torch.utils.flop_counter import FlopCounterMode

    delay = int(run.rl["policy_delay"])
    with FlopCounterMode(display=False) as counter:
        for _ in range(delay):
            run.updater.step()
    return counter.get_total_flops() / delay


def fp32_matmul_rate(args) -> dict:
    """GFLOP/s of a float32 ``addmm`` at the attention policies' typical shape (best of 3 blocks, CPU time)."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(_compose(["policy=eit", f"scale={args.scale}", "out=/tmp/blockrl-rl-throughput"]),
                                 resolve=True)
    m, k, n = 3 * args.batch_size, int(cfg["policy"]["embed_dim"]), int(cfg["policy"]["mlp_hidden"])
    x, w, b = torch.randn(m, k), torch.randn(k, n), torch.randn(n)
    best = min(_timed(lambda: torch.addmm(b, x, w), 200)[1] for _ in range(3))
    return {"shape": [m, k, n], "gflops": 2 * m * k * n / best / 1e9}


def plain_td3_rates(args) -> dict:
    """The yardstick: a plain PyTorch TD3 step (twin critics, target smoothing, delayed actor, polyak) on MLPs of
    the MLP policy's sizes and input width, on random tensors: what an update costs without any framework."""
    import copy

    from omegaconf import OmegaConf
    from torch import nn

    from blockrl.encoders.state import StateEncoder

    cfg = OmegaConf.to_container(_compose(["policy=mlp", f"scale={args.scale}", "out=/tmp/blockrl-rl-throughput"]),
                                 resolve=True)
    hidden, layers = int(cfg["policy"]["mlp_hidden"]), int(cfg["policy"]["num_layers"])
    layout = StateEncoder(args.num_objects).layout

    def mlp(i, o):
        dims = [i] + [hidden] * layers
        mods = [m for a, b in zip(dims, dims[1:]) for m in (nn.Linear(a, b), nn.ReLU())]
        return nn.Sequential(*mods, nn.Linear(dims[-1], o))

    obs_dim = 2 * (len(layout.agent) + len(layout.objects)) * layout.slot_dim
    actor, critics = mlp(obs_dim, 3), nn.ModuleList([mlp(obs_dim + 3, 1), mlp(obs_dim + 3, 1)])
    actor_t, critics_t = copy.deepcopy(actor), copy.deepcopy(critics)
    opt_a, opt_c = torch.optim.Adam(actor.parameters(), 1e-3), torch.optim.Adam(critics.parameters(), 1e-3)
    b = args.batch_size
    o, o2, a, r = torch.randn(b, obs_dim), torch.randn(b, obs_dim), torch.rand(b, 3) * 2 - 1, -torch.rand(b, 1)
    step = [0]

    def update():
        with torch.no_grad():
            na = (torch.tanh(actor_t(o2)) + (0.2 * torch.randn_like(a)).clamp(-0.5, 0.5)).clamp(-1, 1)
            x2 = torch.cat([o2, na], -1)
            y = r + 0.98 * torch.min(critics_t[0](x2), critics_t[1](x2))
        x = torch.cat([o, a], -1)
        loss = sum((c(x) - y).pow(2).mean() for c in critics)
        opt_c.zero_grad()
        loss.backward()
        opt_c.step()
        step[0] += 1
        if step[0] % 2 == 0:
            loss_a = -critics[0](torch.cat([o, torch.tanh(actor(o))], -1)).mean()
            opt_a.zero_grad()
            loss_a.backward()
            opt_a.step()
            with torch.no_grad():
                for net, tgt in ((actor, actor_t), (critics, critics_t)):
                    for p, pt in zip(net.parameters(), tgt.parameters()):
                        pt.lerp_(p, 0.05)

    update()
    wall, cpu = _timed(update, max(args.updates, 50))
    return {"policy": "plain_torch_td3_mlp", "ms_per_update": 1000 * wall, "cpu_s_per_update": cpu,
            "obs_dim": obs_dim, "hidden": hidden, "layers": layers}


def collection_rates(args) -> dict:
    from omegaconf import OmegaConf
    from torchrl.collectors import Collector
    from torchrl.envs import SerialEnv, StepCounter, TransformedEnv

    from blockrl.encoders.scene_model import build_scene_model
    from blockrl.policies import get_policy
    from blockrl.rl.envs import make_env
    from blockrl.rl.exploration import ExplorationPolicy

    cfg = _compose(["encoder=blockslot", f"scale={args.encoder_scale}", f"env.num_objects={args.num_objects}",
                    "policy=eit", "out=/tmp/blockrl-rl-throughput"])
    enc = build_scene_model(OmegaConf.to_container(cfg.encoder, resolve=True)).eval()
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    env_cfg["segmentation"] = False
    T, n = 10, args.envs
    env = make_env(env_cfg, enc, num_envs=n, horizon=T, seed=0)
    actor = get_policy(OmegaConf.to_container(cfg.policy, resolve=True)).make_actor(enc.layout)
    col = Collector(env, ExplorationPolicy(actor), frames_per_batch=n * T, total_frames=n * T * (args.iters + 1),
                    reset_at_each_iter=True, auto_register_policy_transforms=False)
    it = iter(col)
    next(it)  # warm-up
    t, c = time.perf_counter(), time.process_time()
    frames = sum(next(it).numel() for _ in range(args.iters))
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    col.shutdown()

    from hydra.utils import instantiate

    def one():
        return TransformedEnv(instantiate({**env_cfg, "seed": 0}), StepCounter(T))

    raw = SerialEnv(n, [one] * n)
    raw.rollout(2, break_when_any_done=False)
    t, c = time.perf_counter(), time.process_time()
    raw.rollout(T * args.iters, break_when_any_done=False)
    rw, rc = time.perf_counter() - t, time.process_time() - c
    raw.close()
    return {"envs": n, "views": 3, "image_size": env_cfg["image_size"], "encoder_scale": args.encoder_scale,
            "steps_per_s": frames / wall, "steps_per_cpu_s": frames / cpu,
            "env_only_steps_per_s": n * T * args.iters / rw, "env_only_steps_per_cpu_s": n * T * args.iters / rc}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--num-objects", type=int, default=2)
    ap.add_argument("--scale", default="paper", help="policy sizes (conf/scale)")
    ap.add_argument("--encoder-scale", default="tiny", help="SceneModel sizes for the collection benchmark")
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--peak-size", type=int, default=2048, help="side of the square matmul of matmul_peak_gflops")
    ap.add_argument("--skip-collection", action="store_true")
    ap.add_argument("--policies", default="mlp,eit,bt")
    ap.add_argument("--compile", action="store_true", help="rl.compile=true: the networks under torch.compile")
    args = ap.parse_args()
    if min(args.batch_size, args.updates, args.peak_size) < 1:
        ap.error("--batch-size, --updates and --peak-size must be >= 1")
    library_logs_to_stderr()  # stdout carries the one JSON object only
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    out = {"benchmark": "rl_throughput", "machine": machine_info(), "batch_size": args.batch_size,
           "num_objects": args.num_objects, "policy_scale": args.scale, "threads": args.threads,
           "updates": [update_rates(p, args) for p in args.policies.split(",")]}
    plain = plain_td3_rates(args)
    out["plain_td3"] = plain
    out["fp32_matmul"] = rate = fp32_matmul_rate(args)
    out["matmul_peak"] = peak = matmul_peak(args.peak_size)
    out["matmul_peak_gflops"] = peak["gflops"]
    for row in out["updates"]:  # the framework's cost over the bare step (target: the MLP update within 1.5x)
        row["cpu_ratio_to_plain_td3"] = row["cpu_s_per_update"] / plain["cpu_s_per_update"]
        row["arithmetic_floor_ms"] = 1000 * row["gflop_per_update"] / rate["gflops"]
        row["matmul_peak_gflops"] = peak["gflops"]
        row["floor_ratio"] = row["cpu_s_per_update"] / (row["flops_per_update"] / (peak["gflops"] * 1e9))
        if "compiled" in row:
            row["compiled"]["floor_ratio"] = row["compiled"]["cpu_s_per_update"] / (
                row["flops_per_update"] / (peak["gflops"] * 1e9))
    if not args.skip_collection:
        out["collection"] = collection_rates(args)
    out["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()

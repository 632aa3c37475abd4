"""RL throughput: TD3 updates/s (MLP, EIT, BT) against a plain PyTorch TD3 step, HER sampling time, collection
steps/s through the image encoder; prints ONE JSON object.

    .venv/bin/python benchmarks/rl_throughput.py [--batch-size 512] [--num-objects 2] [--scale small]

- ``updates``: one ``blockrl-train`` gradient step (``Trainer.update``: HER sample from a filled buffer of
  ``encoder=state`` latents, critic step on both twins, actor step + soft target update every 2nd step) at
  ``--batch-size``, actor + critic of each policy at ``--scale`` sizes; ``cpu_s_per_update`` is the process's
  CPU time, robust to other jobs sharing the machine (wall-clock rates are not).
- ``plain_td3``: the same TD3 step written in plain PyTorch on MLPs of the MLP policy's sizes, timed in the same
  run; each policy's ``cpu_ratio_to_plain_td3`` is its update's CPU time over this yardstick's.
- ``her_sample``: ``HERReplayBuffer.sample(batch)`` alone (ms per batch).
- ``gflop_per_update`` (``torch.utils.flop_counter``: matmuls and attention, forward and backward, averaged over a
  critic-only and a critic + actor step) and ``fp32_matmul``: this CPU's float32 rate on a matmul of the attention
  policies' shape (``[batch * 3 tokens, embed] x [embed, mlp_hidden]``); their quotient ``arithmetic_floor_ms`` is
  what an update would cost if it did nothing but its arithmetic at that rate (no kernel or framework overhead).
- ``--policies`` entries may carry policy options after colons, e.g. ``bt:slot_tokens=all`` (``policy.slot_tokens=all``).
- ``collection``: env steps/s of ``Collector`` over ``SerialEnv(n)`` of the rendering ``FrankaPushEnv`` (3 views)
  with the frozen image encoder (a randomly initialised block-slot SceneModel at ``--encoder-scale``) as the
  ``EncoderTransform``, the EIT actor with exploration noise as the policy; and the same env without encoder.
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch

from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info


def _compose(overrides):
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    import blockrl.cli.train as train_mod

    conf = str(Path(train_mod.__file__).parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        return compose("train", overrides=overrides)


def _timed(fn, n):
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n, (time.process_time() - c) / n


def update_rates(policy, args) -> dict:
    from omegaconf import OmegaConf

    from blockrl.cli.train import Trainer

    name, *options = policy.split(":")
    cfg = OmegaConf.to_container(_compose([
        "encoder=state", f"policy={name}", f"env.num_objects={args.num_objects}", f"scale={args.scale}",
        "out=/tmp/blockrl-rl-throughput", f"rl.batch_size={args.batch_size}", "rl.num_envs=4", "wandb=false",
        *(f"policy.{o}" for o in options)]), resolve=True)
    tr = Trainer(cfg, "/tmp/blockrl-rl-throughput")
    while tr.buffer.num_episodes < 16:  # random-action episodes fill the buffer
        tr.buffer.extend(tr.env.rollout(tr.T, break_when_any_done=False))
        tr.buffer.assembler.reset()
    tr.update()
    gflop = update_gflop(tr)
    wall, cpu = _timed(tr.update, args.updates)
    s_wall, s_cpu = _timed(lambda: tr.buffer.sample(args.batch_size), 20)
    tr.env.close()
    return {"policy": policy, "updates_per_s": 1 / wall, "ms_per_update": 1000 * wall,
            "cpu_s_per_update": cpu, "gflop_per_update": gflop,
            "her_sample_ms": 1000 * s_wall, "her_sample_cpu_ms": 1000 * s_cpu,
            "actor_params": sum(p.numel() for p in tr.actor.parameters()),
            "slots": [tr.layout.num_slots, tr.layout.slot_dim]}


def update_gflop(tr) -> float:
    """Floating-point work of one ``Trainer.update`` (mean of a critic-only and a critic + actor step), in GFLOP."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        for _ in range(int(tr.rl["policy_delay"])):
            tr.update()
    return counter.get_total_flops() / int(tr.rl["policy_delay"]) / 1e9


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
    from blockrl.cli.train import ExplorationPolicy, make_env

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
    ap.add_argument("--skip-collection", action="store_true")
    ap.add_argument("--policies", default="mlp,eit,bt")
    args = ap.parse_args()
    library_logs_to_stderr()  # stdout carries the one JSON object only
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    out = {"benchmark": "rl_throughput", "machine": machine_info(), "batch_size": args.batch_size,
           "num_objects": args.num_objects, "policy_scale": args.scale,
           "updates": [update_rates(p, args) for p in args.policies.split(",")]}
    plain = plain_td3_rates(args)
    out["plain_td3"] = plain
    out["fp32_matmul"] = rate = fp32_matmul_rate(args)
    for row in out["updates"]:  # the framework's cost over the bare step (the target: MLP within 1.5x)
        row["cpu_ratio_to_plain_td3"] = row["cpu_s_per_update"] / plain["cpu_s_per_update"]
        row["arithmetic_floor_ms"] = 1000 * row["gflop_per_update"] / rate["gflops"]
    if not args.skip_collection:
        out["collection"] = collection_rates(args)
    out["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()

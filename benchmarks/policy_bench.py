"""Micro-benchmark: TD3 gradient updates per second for a policy's actor + twin critic; prints ONE JSON object.

    .venv/bin/python benchmarks/policy_bench.py --policies eit,bt,mlp --scale paper

One *update* = a critic step (TD3Loss.value_loss on both twins, backward, Adam step, soft target update) plus an
actor step (actor_loss, backward, Adam) every ``policy_delay`` updates, on a random batch of latents, i.e. what
``blockrl-train`` does per gradient step. Policy sizes are the Hydra config's (``conf/policy/<name>.yaml`` at
``scale=<scale>``, :func:`policy_config`); :data:`SCALES` maps each scale to the attention policies' sizes.
"""
from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import torch
from tensordict import TensorDict

import blockrl

from blockrl.encoders.layout import SlotLayout
from blockrl.policies.common import ACTION_KEY, GOAL_SLOTS_KEY, SLOTS_KEY
from blockrl.policies.factory import get_policy


def random_batch(layout: SlotLayout, batch_size: int, action_dim: int = 3, device="cpu") -> TensorDict:
    """A TD3 training batch of random latents: ``slots``, ``goal_slots`` ``[B, N, D]``, ``action`` ``[B, 3]`` and
    ``next`` (``slots``, ``goal_slots``, ``reward``, ``done``, ``terminated``), the keys the TD3 loss reads."""
    n, d = layout.num_slots, layout.slot_dim
    g = torch.randn(batch_size, n, d, device=device)

    def obs():
        return {SLOTS_KEY: torch.randn(batch_size, n, d, device=device), GOAL_SLOTS_KEY: g}

    zeros = torch.zeros(batch_size, 1, dtype=torch.bool, device=device)
    return TensorDict(
        {
            **obs(),
            ACTION_KEY: torch.rand(batch_size, action_dim, device=device) * 2 - 1,
            "next": {**obs(), "reward": -torch.rand(batch_size, 1, device=device), "done": zeros, "terminated": zeros},
        },
        batch_size=[batch_size],
        device=device,
    )


def make_td3_loss(factory, layout: SlotLayout, deactivate_vmap: bool | None = None, gamma: float = 0.98):
    """``TD3Loss`` with this factory's actor and one critic (twinned by ``num_qvalue_nets=2``)."""
    from torchrl.objectives import TD3Loss
    from torchrl.objectives.utils import ValueEstimators

    dv = factory.deactivate_vmap if deactivate_vmap is None else deactivate_vmap
    loss = TD3Loss(
        factory.make_actor(layout),
        factory.make_critic(layout),
        bounds=(-1.0, 1.0),
        num_qvalue_nets=2,
        policy_noise=0.2,
        noise_clip=0.5,
        deactivate_vmap=dv,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    return loss


def update_throughput(
    policy="bt",
    layout: SlotLayout | None = None,
    batch_size: int = 512,
    num_updates: int = 20,
    warmup: int = 3,
    policy_delay: int = 2,
    deactivate_vmap: bool | None = None,
    device: str = "cpu",
    lr: float = 5e-4,
    tau: float = 0.05,
    **policy_overrides,
) -> dict:
    """Gradient updates/s of TD3 on ``policy`` (name, factory or config) at ``batch_size``; returns a JSON-able dict.

    ``layout`` defaults to the state encoder's layout for 3 objects.
    """
    from torchrl.objectives import SoftUpdate

    if layout is None:
        from blockrl.encoders.state import StateEncoder

        layout = StateEncoder(3).layout
    factory = get_policy(policy, **policy_overrides)
    loss = make_td3_loss(factory, layout, deactivate_vmap).to(device)
    updater = SoftUpdate(loss, tau=tau)
    opt_q = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=lr)
    opt_a = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=lr)
    batch = random_batch(layout, batch_size, factory.action_dim, device)

    def step(i: int) -> None:
        q_loss, _ = loss.value_loss(batch)
        opt_q.zero_grad(set_to_none=True)
        q_loss.backward()
        opt_q.step()
        if i % policy_delay == 0:
            a_loss, _ = loss.actor_loss(batch)
            opt_a.zero_grad(set_to_none=True)
            a_loss.backward()
            opt_a.step()
        updater.step()

    for i in range(warmup):
        step(i)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(num_updates):
        step(i)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_actor = sum(p.numel() for p in factory.make_actor(layout).parameters())
    n_critic = sum(p.numel() for p in factory.make_critic(layout).parameters())
    return {
        "policy": factory.name,
        "config": {k: v for k, v in vars(factory).items()},
        "batch_size": batch_size,
        "num_objects": len(layout.objects),
        "slot_dim": layout.slot_dim,
        "deactivate_vmap": loss.deactivate_vmap,
        "policy_delay": policy_delay,
        "device": device,
        "torch_threads": torch.get_num_threads(),
        "actor_params": n_actor,
        "critic_params": n_critic,
        "updates_per_s": num_updates / dt,
        "ms_per_update": 1000 * dt / num_updates,
        # CPU seconds of this process per update: robust to other jobs sharing the cores (wall time is not)
        "cpu_s_per_update": cpu / num_updates,
        "load_avg_1min": _load_avg(),
    }


def _load_avg() -> float | None:
    try:
        import os

        return os.getloadavg()[0]
    except (OSError, AttributeError):
        return None


CONF = Path(blockrl.__file__).resolve().parent / "conf"
#: the size options of the attention policies (EIT, BT) in ``conf/scale/*.yaml``'s ``policy`` section
ATTENTION_SIZES = ("embed_dim", "num_heads", "mlp_hidden", "head_layers")


def policy_config(policy: str, scale: str) -> dict:
    """``conf/policy/<policy>.yaml`` as ``blockrl-train policy=<policy> scale=<scale>`` composes it (resolved,
    ``_target_`` included: :func:`~blockrl.policies.factory.get_policy` instantiates it)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"policy={policy}", f"scale={scale}"])
    return OmegaConf.to_container(cfg.policy, resolve=True)


class _ScaleSizes(Mapping):
    """``SCALES[scale]``: the attention policies' sizes at that scale, read from the Hydra config on access."""

    def __iter__(self) -> Iterator[str]:
        return iter(sorted(p.stem for p in (CONF / "scale").glob("*.yaml")))

    def __len__(self) -> int:
        return len(list(iter(self)))

    def __getitem__(self, scale: str) -> dict:
        if scale not in list(self):
            raise KeyError(scale)
        cfg = policy_config("eit", scale)
        return {k: cfg[k] for k in ATTENTION_SIZES}


SCALES: Mapping[str, dict] = _ScaleSizes()


def main(argv=None) -> None:
    """``benchmarks/policy_bench.py --policies eit,bt --scale paper``: prints one JSON object."""
    import argparse
    import json
    import warnings

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policies", default="eit,bt")
    ap.add_argument("--scale", default="paper", choices=sorted(SCALES))
    ap.add_argument("--num-objects", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=512)
    ap.add_argument("--updates", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--vmap", choices=["default", "on", "off", "both"], default="default",
                    help="TD3Loss vmap over the twin critics (default: the factory's deactivate_vmap)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    from blockrl.encoders.state import StateEncoder

    layout = StateEncoder(args.num_objects).layout
    modes = {"default": [None], "on": [False], "off": [True], "both": [True, False]}[args.vmap]
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in args.policies.split(","):
            cfg = policy_config(name, args.scale)
            for dv in modes:
                r = update_throughput(cfg, layout, args.batch_size, args.updates, deactivate_vmap=dv,
                                      device=args.device)
                results.append(r)
    print(json.dumps({"benchmark": "policy_update_throughput", "scale": args.scale, "results": results}))


if __name__ == "__main__":
    main()

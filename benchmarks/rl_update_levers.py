"""Speed levers for the attention policies' gradient step on a CPU; prints ONE JSON object.

    .venv/bin/python benchmarks/rl_update_levers.py [--batch-size 256] [--num-objects 1] [--scale small]

For each policy (``eit``, ``bt``) at ``--scale`` sizes, the critic's forward + backward on a batch of
``encoder=state`` latents (the unit of work a TD3 update repeats about five times), under each lever:

- ``fp32``: eager float32, the default (attention over up to ``SMALL_ATTENTION_KEYS`` keys written out);
- ``sdpa_every_size``: the same with every attention through ``F.scaled_dot_product_attention`` (the old default);
- ``bf16_autocast``: ``torch.autocast("cpu", torch.bfloat16)`` (AMX/AVX512-BF16 matmuls where the CPU has them);
- ``compile``: ``torch.compile`` of the network (inductor; compile time excluded).

And, for the attention kernel alone (``[B, heads, T, S]`` shapes the policies use), ``F.scaled_dot_product_attention``
against the same attention written as two matmuls with softmax, and with a hand-written softmax (``torch.softmax``
over a last dim of 2-8 entries is several times slower than ``exp / sum`` on CPUs). Times are CPU seconds of this
process (``time.process_time``), the minimum over ``--repeats`` blocks, robust to other jobs sharing the machine.
"""
from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch
import torch.nn.functional as F

import blockrl.policies.common as policy_common
from policy_bench import SCALES  # benchmarks/, beside this script
from blockrl.cli.pretrain import cpu_has_fast_bf16
from blockrl.utils.machine import machine_info


def best_cpu_ms(fn, n: int, repeats: int) -> float:
    for _ in range(3):
        fn()
    best = float("inf")
    for _ in range(repeats):
        c = time.process_time()
        for _ in range(n):
            fn()
        best = min(best, (time.process_time() - c) / n)
    return 1000 * best


def critic_levers(policy: str, args) -> dict:
    from blockrl.encoders.state import StateEncoder
    from blockrl.policies.factory import get_policy

    layout = StateEncoder(args.num_objects).layout
    b = args.batch_size
    s = torch.randn(b, layout.num_slots, layout.slot_dim)
    g, a = torch.randn_like(s), torch.rand(b, 3) * 2 - 1
    out = {}
    for lever in ("fp32", "sdpa_every_size", "bf16_autocast", "compile"):
        torch.manual_seed(0)
        net = get_policy(policy, **SCALES[args.scale]).build_net(layout, critic=True)
        fwd = torch.compile(net) if lever == "compile" else net

        def step():
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=lever == "bf16_autocast"):
                q = fwd(s, g, a)
            q.float().sum().backward()

        small_keys = policy_common.SMALL_ATTENTION_KEYS
        policy_common.SMALL_ATTENTION_KEYS = 0 if lever == "sdpa_every_size" else small_keys
        try:
            out[lever] = best_cpu_ms(step, args.n, args.repeats)
        except Exception as e:  # noqa: BLE001 - a lever this torch build cannot run is reported, not fatal
            out[lever] = f"failed: {type(e).__name__}: {str(e)[:200]}"
        finally:
            policy_common.SMALL_ATTENTION_KEYS = small_keys
    base = out["fp32"]
    return {"policy": policy, "critic_fwd_bwd_cpu_ms": out,
            "speedup_over_fp32": {k: base / v for k, v in out.items() if isinstance(v, float)}}


def _softmax(w: torch.Tensor) -> torch.Tensor:
    w = (w - w.amax(-1, keepdim=True)).exp()
    return w / w.sum(-1, keepdim=True)


def attention_levers(args) -> list[dict]:
    impls = {
        "sdpa": lambda q, k, v: F.scaled_dot_product_attention(q, k, v),
        "matmul_softmax": lambda q, k, v: torch.softmax(q @ k.transpose(-1, -2) * q.shape[-1] ** -0.5, -1) @ v,
        "matmul_manual_softmax": lambda q, k, v: _softmax(q @ k.transpose(-1, -2) * q.shape[-1] ** -0.5) @ v,
    }
    rows = []
    for t, s_len in ((3, 3), (2, 3), (4, 4), (8, 8)):
        q = torch.randn(args.batch_size, 4, t, 16, requires_grad=True)
        k, v = (torch.randn(args.batch_size, 4, s_len, 16, requires_grad=True) for _ in range(2))
        row = {"shape_b_h_t_s_e": [args.batch_size, 4, t, s_len, 16]}
        for name, f in impls.items():
            row[f"{name}_fwd_bwd_cpu_ms"] = best_cpu_ms(lambda f=f: f(q, k, v).sum().backward(), args.n, args.repeats)
            with torch.no_grad():
                row[f"{name}_fwd_cpu_ms"] = best_cpu_ms(lambda f=f: f(q, k, v), args.n, args.repeats)
        x = torch.randn(args.batch_size, 4, t, s_len)
        row["torch_softmax_ms"] = best_cpu_ms(lambda: x.softmax(-1), 4 * args.n, args.repeats)
        row["manual_softmax_ms"] = best_cpu_ms(lambda: _softmax(x), 4 * args.n, args.repeats)
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--num-objects", type=int, default=1)
    ap.add_argument("--scale", default="small", choices=sorted(SCALES))
    ap.add_argument("--policies", default="eit,bt")
    ap.add_argument("--n", type=int, default=10, help="calls per timed block")
    ap.add_argument("--repeats", type=int, default=5, help="timed blocks; the minimum is reported")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    warnings.simplefilter("ignore")
    out = {"benchmark": "rl_update_levers", "machine": machine_info(), "batch_size": args.batch_size,
           "num_objects": args.num_objects, "policy_scale": args.scale, "cpu_fast_bf16": cpu_has_fast_bf16(),
           "critic": [critic_levers(p, args) for p in args.policies.split(",")],
           "attention": attention_levers(args)}
    out["load_avg_1min_end"] = os.getloadavg()[0]
    print(json.dumps(out))


if __name__ == "__main__":
    main()

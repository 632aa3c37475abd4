"""Encoder throughput: prints ONE JSON object.

    .venv/bin/python benchmarks/encoder_throughput.py [--reps 3] [--threads 2] [--skip-scales]

- ``reference_step_ms``: one training step (forward, backward, Adam) of OUR SceneModel at the Reference
  config (3 input views 64x64, batch 8, 1024 target rays/scene, 5 slots of 64, 15+15 octaves, conv stem
  183->96->192 | 192->192->384 | 384->384->768 + 1x1 to 768, 2 transformer layers 12x64 / MLP 1536, decoder with
  2 cross-attention layers on 180-dim queries, mixer/render width 64), with every lever on; ``naive_reference_step_ms``
  the same config with every lever off (one fused first conv, NCHW, fp32, broadcast mixer, for-each Adam), measured in the same
  process, interleaved, so both see the same machine load. ``levers`` adds the levers one at a time. ``--amp``
  follows ``blockrl-pretrain``'s ``amp`` (``auto``: bf16 autocast only on CPUs with native bf16, else the whole
  ladder in fp32, the path pretraining takes there; ``amp_path`` says which was timed). ``--public-osrt CHECKOUT``
  times the public OSRT step (github.com/stelzner/osrt at the same config, ``benchmarks/public_osrt.py``; fetch
  it with ``git clone https://github.com/stelzner/osrt /tmp/osrt-public && .venv/bin/pip install einops``) in
  the same rounds: ``public_osrt_step_ms``, ``ratio_vs_public_osrt`` (CPU time); ``--public-osrt-ms`` takes a
  time measured elsewhere instead. ``reference_gflop_per_step`` (counted), ``matmul_peak_gflops`` (this CPU, one
  thread, measured here), ``reference_floor_ms`` (those FLOPs at that peak), ``floor_ratio`` (our step's CPU time
  over it) and ``half_public_osrt_vs_floor`` (below 1: half the public step is faster than our FLOPs allow). Each is
  given as wall time and as process CPU time (``*_cpu_ms``): with ``--threads 1`` the CPU time is what the step
  costs regardless of other jobs sharing the cores; wall time on a busy machine is inflated by them.
- ``tiny`` / ``small``: training steps/s and peak RSS of ``scale=tiny|small`` blockslot models (fresh processes).
- ``encode_latency_ms``: what RL pays per env step: encode 3 views of 64x64, batch 1, no grad (cached ray part
  for fixed cameras vs recomputed).
- ``mixer``: einsum vs naive broadcast Slot Mixer mix; ``block_gru``: per-block GRU (einsum over [M, ...]
  weights) vs SysBinder's masked dense GRU.

Timings are medians of few repetitions on a CPU shared with other jobs: expect noise of tens of percent (the
JSON records the load average). Wall-clock numbers are never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import torch

from blockrl.utils.machine import machine_info

REF = dict(num_slots=5, slot_dim=64, num_agent_slots=1, slot_update="vanilla", slot_iters=3, slot_mlp_hidden=128,
           ray_encoding=dict(origin_octaves=15, origin_start=-5, dir_octaves=15, dir_start=0),
           encoder=dict(conv_blocks=[[96, 192], [192, 384], [384, 768]], out_dim=768, depth=2, heads=12, dim_head=64,
                        mlp_dim=1536),
           decoder=dict(depth=2, heads=12, dim_head=5, mlp_dim=128, mix_dim=64, render_hidden=64, render_layers=4))
AMP = os.environ.get("BLOCKRL_BENCH_AMP", "auto")  # --amp, passed to the worker processes
PUBLIC_OSRT = os.environ.get("BLOCKRL_BENCH_PUBLIC_OSRT")  # --public-osrt, likewise


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _batch(b, v, hw, r, seed=0):
    """A loader-format batch with random hemisphere cameras per scene (as in training)."""
    from blockrl.data.rays import get_rays
    from blockrl.data.synthetic import SyntheticScenes

    g = torch.Generator().manual_seed(seed)
    data = SyntheticScenes(num_scenes=b, num_views=v + 1, size=hw, num_objects=3, seed=seed)
    return data.batch(torch.arange(b), v, r, g)


def _model(cfg, naive=False, **over):
    from blockrl.encoders import SceneModel

    enc, dec = dict(cfg["encoder"]), dict(cfg["decoder"])
    if naive:
        enc.update(channels_last=False, stem_mode="fused")
        dec.update(mixer="broadcast")
    enc.update(over.pop("encoder", {}))
    dec.update(over.pop("decoder", {}))
    m = SceneModel(**{**cfg, "encoder": enc, "decoder": dec, **over})
    return m


def _stepper(model, batch, bf16, fused_adam=True):
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, fused=fused_adam)

    def step():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()
    return step


def _median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2]


def reference(reps: int) -> dict:
    """Lever ladder at the reference config, interleaved round-robin so load changes hit every variant.

    The bf16 rung and the rungs after it autocast to bf16 only where pretraining's ``amp`` would (``--amp auto``:
    CPUs with native bf16, :func:`blockrl.cli.pretrain.cpu_has_fast_bf16`); elsewhere the ladder stays fp32, the
    path ``blockrl-pretrain`` takes there, and ``amp_path`` says which one was timed."""
    torch.manual_seed(0)
    batch = _batch(8, 3, 64, 1024)
    split = dict(channels_last=True, stem_mode="split")
    bf16 = _bf16_flag()
    ladder = [  # (name, model options, bf16 autocast, fused Adam)
        ("naive", dict(naive=True), False, False),
        ("+channels_last", dict(naive=True, encoder=dict(channels_last=True)), False, False),
        ("+split_first_conv", dict(naive=True, encoder=split), False, False),
        *([("+bf16_autocast", dict(naive=True, encoder=split), True, False)] if bf16 else []),
        ("+einsum_mixer", dict(), bf16, False),
        ("+fused_adam (ours)", dict(), bf16, True),
    ]
    steps = {}
    for name, kw, bf16, fused in ladder:
        torch.manual_seed(0)
        steps[name] = _stepper(_model(REF, **kw), batch, bf16, fused)
        steps[name]()  # warm-up (oneDNN primitive creation)
    if PUBLIC_OSRT:
        from public_osrt import public_stepper

        torch.manual_seed(0)
        steps["public_osrt"] = public_stepper(PUBLIC_OSRT, REF, batch)
        steps["public_osrt"]()
    times = {k: [] for k in steps}
    cpu = {k: [] for k in steps}
    for _ in range(reps):
        for name, fn in steps.items():
            t, c = time.perf_counter(), time.process_time()
            fn()
            times[name].append(1000 * (time.perf_counter() - t))
            cpu[name].append(1000 * (time.process_time() - c))
    med = {k: round(_median(v), 1) for k, v in times.items()}
    med_cpu = {k: round(_median(v), 1) for k, v in cpu.items()}
    public = {}
    if PUBLIC_OSRT:
        public = {"public_osrt_step_ms": med.pop("public_osrt"), "public_osrt_step_cpu_ms": med_cpu.pop("public_osrt")}
    names = list(med)
    floor = arithmetic_floor({"naive": steps["naive"], "ours": steps[names[-1]],
                              **({"public_osrt": steps["public_osrt"]} if PUBLIC_OSRT else {})})
    levers = {n: {"step_ms": med[n], "speedup_vs_previous": round(med[names[i - 1]] / med[n], 2) if i else 1.0,
                  "step_cpu_ms": med_cpu[n],
                  "cpu_speedup_vs_previous": round(med_cpu[names[i - 1]] / med_cpu[n], 2) if i else 1.0}
              for i, n in enumerate(names)}
    ours, naive = med[names[-1]], med["naive"]
    return {"reference_step_ms": ours, "naive_reference_step_ms": naive,
            "reference_step_cpu_ms": med_cpu[names[-1]], "naive_reference_step_cpu_ms": med_cpu["naive"],
            "speedup_vs_naive_cpu": round(med_cpu["naive"] / med_cpu[names[-1]], 2),
            "speedup_vs_naive": round(naive / ours, 2), "levers": levers, **public, **floor,
            "floor_ratio": round(med_cpu[names[-1]] / floor["reference_floor_ms"], 2),
            "amp": AMP, "amp_path": "bf16" if bf16 else "fp32",
            "all_times_ms": {k: [round(x) for x in v] for k, v in times.items()},
            "bf16_cpu": _bf16_flag()}


def arithmetic_floor(steps: dict) -> dict:
    """FLOPs of one step of each model (``FlopCounterMode``: forward and backward; Adam's few elementwise ops are
    not counted) and this CPU's one-thread float32 matmul peak, measured here: ``reference_floor_ms`` is our step's
    work at that peak, the time no kernel can beat at these FLOPs."""
    from torch.utils.flop_counter import FlopCounterMode

    from blockrl.utils.machine import matmul_peak

    gflop = {}
    for name, fn in steps.items():
        with FlopCounterMode(display=False) as counter:
            fn()
        gflop[name] = counter.get_total_flops() / 1e9
    peak = matmul_peak()["gflops"]
    out = {"matmul_peak_gflops": round(peak, 1), "reference_floor_ms": round(1000 * gflop["ours"] / peak, 1),
           **{f"{'reference' if k == 'ours' else k}_gflop_per_step": round(v, 1) for k, v in gflop.items()}}
    if "public_osrt" in gflop:
        out["public_osrt_floor_ms"] = round(1000 * gflop["public_osrt"] / peak, 1)
    return out


def _bf16_flag() -> bool:
    """bf16 autocast as ``blockrl-pretrain amp=AMP`` would use it on this CPU."""
    from blockrl.cli.pretrain import cpu_has_fast_bf16

    return AMP == "bf16" or (AMP == "auto" and cpu_has_fast_bf16())


def scale_run(scale: str, reps: int) -> dict:
    """Steps/s and peak RSS of the blockslot model of one scale (run in a fresh process)."""
    from hydra import compose, initialize_config_dir

    import blockrl
    from blockrl.encoders import build_scene_model

    base = _rss_mb()
    conf = os.path.join(os.path.dirname(blockrl.__file__), "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("pretrain", overrides=["data=synthetic", "out=/tmp/unused", f"scale={scale}", "encoder=blockslot"])
    size = int(cfg.scale.dataset.image_size) if "dataset" in cfg.scale and "image_size" in cfg.scale.dataset else 64
    b, v, r = int(cfg.batch_size), int(cfg.num_input_views), int(cfg.rays_per_scene)
    torch.manual_seed(0)
    model = build_scene_model(cfg.encoder)
    batch = _batch(b, v, size, r)
    bf16 = _bf16_flag()
    step = _stepper(model, batch, bf16)
    step()
    n = max(2, reps * (4 if scale == "tiny" else 1))
    t = time.perf_counter()
    for _ in range(n):
        step()
    dt = (time.perf_counter() - t) / n
    return {"steps_per_s": round(1 / dt, 2), "step_ms": round(1000 * dt, 1), "batch": b, "views": v, "image": size,
            "rays_per_scene": r, "params": sum(p.numel() for p in model.parameters()), "bf16": bf16,
            "peak_rss_mb": round(_rss_mb(), 1), "rss_before_model_mb": round(base, 1)}


def encode_latency(reps: int) -> dict:
    """Batch 1, 3 views of 64x64, no grad: cached ray part (fixed cameras) vs recomputed."""
    from hydra import compose, initialize_config_dir

    import blockrl
    from blockrl.encoders import build_scene_model

    conf = os.path.join(os.path.dirname(blockrl.__file__), "conf")
    batch = _batch(1, 3, 64, 16)
    args = (batch["input_pixels"], batch["input_extrinsics"], batch["input_intrinsics"])
    out = {}
    models = {}
    for scale in ("tiny", "small"):
        with initialize_config_dir(config_dir=conf, version_base="1.3"):
            cfg = compose("pretrain", overrides=["data=synthetic", "out=/tmp/unused", f"scale={scale}"])
        models[scale] = build_scene_model(cfg.encoder).eval()
    models["reference"] = _model(REF).eval()
    for name, m in models.items():
        for bf16 in (False, True):
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                m.encode(*args)
                cached, fresh = [], []
                for _ in range(max(3, reps)):
                    t = time.perf_counter()
                    m.encode(*args)
                    cached.append(1000 * (time.perf_counter() - t))
                    m.encoder.clear_cache()
                    t = time.perf_counter()
                    m.encode(*args)
                    fresh.append(1000 * (time.perf_counter() - t))
            tag = f"{name}_{'bf16' if bf16 else 'fp32'}"
            out[tag] = {"cached_ray_part_ms": round(_median(cached), 2), "recomputed_ms": round(_median(fresh), 2)}
    return out


def _timeit(fn, reps):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(1000 * (time.perf_counter() - t))
    return round(_median(ts), 2)


def mixer_bench(reps: int) -> dict:
    from blockrl.encoders.decoder import mix_broadcast, mix_einsum

    res = {}
    for tag, (b, r, n, d) in {"reference_B8_R1024_N5_D64": (8, 1024, 5, 64), "B8_R8192_N8_D256": (8, 8192, 8, 256)}.items():
        w = torch.softmax(torch.randn(b, r, n), -1).requires_grad_()
        s = torch.randn(b, n, d, requires_grad=True)
        e = _timeit(lambda: mix_einsum(w, s).sum().backward(), max(5, reps))
        br = _timeit(lambda: mix_broadcast(w, s).sum().backward(), max(5, reps))
        res[tag] = {"einsum_fwd_bwd_ms": e, "broadcast_fwd_bwd_ms": br, "speedup": round(br / e, 2),
                    "broadcast_intermediate_mb": round(b * r * n * d * 4 / 2**20, 1)}
    return res


def gru_bench(reps: int) -> dict:
    from masked_block_gru import MaskedDenseBlockGRU  # benchmarks/, beside this script
    from blockrl.encoders.block_slot import GroupGRU

    res = {}
    for tag, (rows, m, d) in {"paper_B40x3_M8_d8": (120, 8, 8), "B40x3_M8_d32": (120, 8, 32),
                              "B40x3_M16_d16": (120, 16, 16)}.items():
        gg = GroupGRU(m, d, d)
        dense = MaskedDenseBlockGRU.from_group(gg)
        x, h = torch.randn(rows, m, d), torch.randn(rows, m, d, requires_grad=True)
        g_ms = _timeit(lambda: gg(x, h).sum().backward(), max(10, reps))
        xf, hf = x.flatten(1), h.detach().flatten(1).requires_grad_()
        d_ms = _timeit(lambda: dense(xf, hf).sum().backward(), max(10, reps))
        res[tag] = {"per_block_gru_ms": g_ms, "masked_dense_gru_ms": d_ms, "speedup": round(d_ms / g_ms, 2),
                    "max_abs_diff": float((gg(x, h).flatten(1) - dense(xf, hf)).abs().max())}
    return res


WORKERS = {"reference": reference, "tiny": lambda r: scale_run("tiny", r), "small": lambda r: scale_run("small", r),
           "encode": encode_latency, "mixer": mixer_bench, "gru": gru_bench}


def _spawn(name: str, reps: int, threads: int, amp: str, public_osrt: str | None = None) -> dict:
    cmd = [sys.executable, __file__, "--worker", name, "--reps", str(reps), "--threads", str(threads)]
    env = {**os.environ, "BLOCKRL_BENCH_AMP": amp, **({"BLOCKRL_BENCH_PUBLIC_OSRT": public_osrt} if public_osrt else {})}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit {res.returncode}"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def public_comparison(ref: dict, public_ms: float | None) -> dict:
    """Ours against the public OSRT step: timed in this run (CPU time, interleaved) or given (``--public-osrt-ms``).
    ``half_public_osrt_vs_floor`` < 1 says half the public step is below our step's arithmetic floor here, so no
    kernel can make ours twice as fast as theirs at these FLOPs."""
    if "public_osrt_step_cpu_ms" in ref:
        public, ours, source = ref["public_osrt_step_cpu_ms"], ref["reference_step_cpu_ms"], "timed in this run (CPU)"
    elif public_ms and "reference_step_ms" in ref:
        public, ours, source = public_ms, ref["reference_step_ms"], "--public-osrt-ms (wall)"
    else:
        return {}
    out = {"public_osrt_source": source, "ratio_vs_public_osrt": round(ours / public, 3),
           "meets_half_of_public_osrt": ours <= public / 2}
    if "reference_floor_ms" in ref:
        out["half_public_osrt_vs_floor"] = round(public / 2 / ref["reference_floor_ms"], 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads (1: CPU time per step is meaningful even when other jobs share the cores)")
    ap.add_argument("--worker", choices=sorted(WORKERS))
    ap.add_argument("--only", nargs="*", choices=sorted(WORKERS), help="run only these parts")
    ap.add_argument("--amp", choices=("auto", "bf16", "none"), default="auto",
                    help="as blockrl-pretrain's amp: auto autocasts to bf16 only on CPUs with native bf16")
    ap.add_argument("--public-osrt", default=None, metavar="CHECKOUT",
                    help="a checkout of github.com/stelzner/osrt: its step is timed beside ours, interleaved "
                         "(benchmarks/public_osrt.py says how to fetch it)")
    ap.add_argument("--public-osrt-ms", type=float, default=None,
                    help="the public OSRT step's time measured elsewhere on this machine (without --public-osrt)")
    a = ap.parse_args()
    if a.public_osrt:
        from public_osrt import import_osrt

        import_osrt(a.public_osrt)  # a bad checkout is refused before any timing starts
        a.public_osrt = os.path.abspath(os.path.expanduser(a.public_osrt))
    torch.set_num_threads(a.threads)
    if a.worker:
        import blockrl  # noqa: F401  (runtime set-up)

        print(json.dumps(WORKERS[a.worker](a.reps)))
        return
    load0 = os.getloadavg()
    parts = a.only or ["reference", "tiny", "small", "encode", "mixer", "gru"]
    results = {p: _spawn(p, a.reps, a.threads, a.amp, a.public_osrt) for p in parts}
    ref = results.pop("reference", {})
    ref.update(public_comparison(ref, a.public_osrt_ms))
    out = {"machine": machine_info(), **{k: ref[k] for k in (
                                   "reference_step_ms", "naive_reference_step_ms", "speedup_vs_naive",
                                   "reference_step_cpu_ms", "naive_reference_step_cpu_ms", "speedup_vs_naive_cpu",
                                   "amp", "amp_path", "matmul_peak_gflops", "reference_gflop_per_step",
                                   "naive_gflop_per_step", "reference_floor_ms", "floor_ratio",
                                   "public_osrt_step_ms", "public_osrt_step_cpu_ms", "public_osrt_gflop_per_step",
                                   "public_osrt_floor_ms", "public_osrt_source", "ratio_vs_public_osrt",
                                   "meets_half_of_public_osrt", "half_public_osrt_vs_floor") if k in ref},
           "levers": ref.get("levers"), "reference_all_times_ms": ref.get("all_times_ms"),
           "reference_error": ref.get("error"), "tiny": results.get("tiny"), "small": results.get("small"),
           "encode_latency_ms_3views_64px_batch1": results.get("encode"), "mixer": results.get("mixer"),
           "block_gru": results.get("gru"), "torch_threads": a.threads,
           "cpu_bf16_native": ref.get("bf16_cpu"), "load_average_before_after": [load0, os.getloadavg()],
           "reps": a.reps,
           "note": "medians of few reps on a CPU shared with other jobs: timing noise of tens of percent"}
    print(json.dumps({k: v for k, v in out.items() if v is not None}))


if __name__ == "__main__":
    main()

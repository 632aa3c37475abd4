"""FrankaPushEnv throughput: env steps/s for several settings and the renderer-only floor, as one JSON object.

    .venv/bin/python benchmarks/env_throughput.py [--steps 200] [--skip-parallel]

Every env number is a ``rollout`` of random actions (TorchRL's own step machinery included), after a warm-up.
``renderer_*`` renders the same scene (3 fixed views) without physics or TorchRL, the floor an env step cannot beat.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import time

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import numpy as np
import torch

from blockrl.utils.logging import library_logs_to_stderr
from blockrl.utils.machine import machine_info


def _env_rate(make, steps: int) -> tuple[float, float]:
    """(steps/s of wall time, steps/s of this process's CPU time: robust to other jobs on a shared machine)."""
    env = make()
    env.rollout(5, break_when_any_done=False)
    t, c = time.perf_counter(), time.process_time()
    env.rollout(steps, break_when_any_done=False)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    n = steps * (env.batch_size[0] if len(env.batch_size) else 1)
    env.close()
    return n / dt, n / dc


def _render_rate(image_size: int, segmentation: bool, n: int) -> tuple[float, float]:
    from blockrl.envs.attributes import ObjectSpec
    from blockrl.envs.cameras import fixed_camera
    from blockrl.envs.scene import TabletopScene

    scene = TabletopScene(2, image_size=image_size, max_views=3)
    scene.set_objects([ObjectSpec("cube", "small", "red"), ObjectSpec("cone", "large", "blue")])
    scene.set_object_poses([[0.05, 0.1], [-0.1, -0.1]])
    cams = [fixed_camera(c) for c in ("front", "left", "right")]
    scene.render(cams, segmentation=segmentation)
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        scene.render(cams, segmentation=segmentation)
    rate = n / (time.perf_counter() - t), n / (time.process_time() - c)
    scene.close()
    return rate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--skip-parallel", action="store_true")
    args = p.parse_args()
    library_logs_to_stderr()  # stdout carries the one JSON object only
    torch.set_num_threads(1)
    from torchrl.envs import ParallelEnv, SerialEnv

    from blockrl.envs import FrankaPushEnv

    n = args.steps
    out: dict = {"machine": machine_info(), "steps_per_setting": n,
                 "units": "[per wall second, per CPU second of this process] env steps (batched: summed over "
                          "sub-envs; ParallelEnv CPU excludes the workers) or 3-view renders"}
    out["renderer_3views_64_rgb"] = _render_rate(64, False, n)
    out["renderer_3views_64_rgb_seg"] = _render_rate(64, True, n)
    out["renderer_3views_128_rgb_seg"] = _render_rate(128, True, n)
    out["env_3cams_64"] = _env_rate(functools.partial(FrankaPushEnv, image_size=64), n)
    out["env_3cams_64_no_seg"] = _env_rate(functools.partial(FrankaPushEnv, image_size=64, segmentation=False), n)
    out["env_3cams_128"] = _env_rate(functools.partial(FrankaPushEnv, image_size=128), n)
    out["env_render_false"] = _env_rate(functools.partial(FrankaPushEnv, render=False), n)
    out["serial2_3cams_64"] = _env_rate(lambda: SerialEnv(2, functools.partial(FrankaPushEnv, image_size=64)), n // 2)
    if not args.skip_parallel:
        out["parallel2_3cams_64"] = _env_rate(
            lambda: ParallelEnv(2, functools.partial(FrankaPushEnv, image_size=64)), n // 2)
        out["parallel2_render_false"] = _env_rate(
            lambda: ParallelEnv(2, functools.partial(FrankaPushEnv, render=False)), n // 2)
    out["load_avg_end"] = os.getloadavg()[0]
    def fmt(v):
        if isinstance(v, tuple):
            return [round(x, 1) for x in v]
        return round(v, 2) if isinstance(v, float) else v

    print(json.dumps({k: fmt(v) for k, v in out.items()}))


if __name__ == "__main__":
    main()

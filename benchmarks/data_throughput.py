"""Dataset throughput: scenes/s generated (1 and 2 workers), pretraining batches/s loaded, bytes per scene.

    .venv/bin/python benchmarks/data_throughput.py [--scenes 48] [--batches 50] [--datasets franka3d clevr3d]

Generation uses each dataset's config at ``scale=tiny|small|paper`` (image size and views; the scene count
is ``--scenes``): ``steady_scenes_per_s`` times rendering once every worker has started (what a long run
sees); ``end_to_end_scenes_per_s`` is a full ``generate_dataset`` run including worker start-up (spawn, imports,
scene build: ``startup_seconds``), checks and writes. Loading reads batches of 8 scenes x 1024 rays with 3
input views from the dataset generated at that scale's image size, in-process (``workers0``) and through one
DataLoader worker (``workers1``). Bytes per scene are exact (from the keys) for every scale. One JSON object.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

import blockrl  # noqa: F401  (MUJOCO_GL, import order)
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from blockrl.data.generate import _init_worker, _worker_sample, build_generator, full_config, generate_dataset, sample_scene
from blockrl.data.loader import make_loader
from blockrl.utils.machine import machine_info

CONF = Path(blockrl.__file__).parent / "conf"


def dataset_cfg(name: str, scale: str, num_scenes: int | None = None) -> dict:
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("generate", overrides=[f"dataset={name}", f"scale={scale}", "out=unused"])
    d = OmegaConf.to_container(cfg.dataset, resolve=True)
    if num_scenes is not None:
        d["num_train"], d["num_test"] = num_scenes, 1
    return d


def bytes_per_scene(cfg: dict) -> int:
    gen = build_generator(cfg)
    return int(sum(torch.Size(s).numel() * torch.empty((), dtype=d).element_size() for s, d in gen.keys().values()))


def _pid_after_sample(task):
    _worker_sample(task)
    return os.getpid()


def steady_rate(cfg: dict, workers: int, n: int) -> float:
    """Scenes/s once every worker has started and built its scene (what a long run sees)."""
    tasks = [("train", i) for i in range(n)]
    if workers == 1:
        gen = build_generator(cfg)
        sample_scene(gen, 0, "train", n)  # warm-up: builds the scene and the GL context
        t = time.perf_counter()
        for p, i in tasks:
            sample_scene(gen, 0, p, i)
        dt = time.perf_counter() - t
        gen.close()
        return n / dt
    with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(full_config(cfg), 0)) as pool:
        pids: set[int] = set()
        while len(pids) < workers:  # until every worker has rendered a scene
            pids |= set(pool.map(_pid_after_sample, [("test", i) for i in range(2 * workers)], chunksize=1))
        t = time.perf_counter()
        for _ in pool.imap(_worker_sample, tasks, chunksize=1):
            pass
        return n / (time.perf_counter() - t)


def load_rate(root: Path, batches: int, num_workers: int) -> float:
    loader = make_loader(root, "train", batch_size=8, num_input_views=3, num_rays=1024, num_workers=num_workers,
                         seed=0)
    it = iter(loader)
    next(it)  # warm-up (worker start, page cache)
    n, t = 0, time.perf_counter()
    while n < batches:
        for _ in it:
            n += 1
            if n >= batches:
                break
        it = iter(loader)
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=48, help="train scenes per generation run")
    ap.add_argument("--batches", type=int, default=50)
    ap.add_argument("--datasets", nargs="+", default=["franka3d", "clevr3d"])
    ap.add_argument("--scales", nargs="+", default=["tiny", "small", "paper"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    out: dict = {"machine": machine_info(), "scenes": args.scenes, "batch": "8 scenes x 1024 rays, 3 input views",
                 "results": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.datasets:
            res: dict = {"bytes_per_scene": {s: bytes_per_scene(dataset_cfg(name, s)) for s in ("tiny", "small", "paper")}}
            for scale in args.scales:
                cfg = dataset_cfg(name, scale, args.scenes)
                r: dict = {"image_size": cfg["height"], "num_views": cfg["num_views"]}
                for workers in (1, 2):
                    root = Path(tmp) / f"{name}-{scale}-w{workers}"
                    m = generate_dataset(cfg, root, workers=workers, progress=False)
                    r[f"workers{workers}"] = {
                        "end_to_end_scenes_per_s": m["scenes_per_s"],  # incl. start-up, checks, writes
                        "startup_seconds": m["first_scene_seconds"],
                        "steady_scenes_per_s": steady_rate(cfg, workers, args.scenes),
                    }
                for nw in (0, 1):
                    r[f"load_batches_per_s_workers{nw}"] = load_rate(Path(tmp) / f"{name}-{scale}-w1", args.batches, nw)
                res[scale] = r
            out["results"][name] = res
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""Dataset generation: deterministic per-scene sampling, worker processes, chunked commits, resume.

``generate_dataset(dataset_cfg, out, seed, workers)`` builds the generator named by ``dataset_cfg._target_``
(``blockrl.data.clevr3d.Clevr3DGenerator``, ``blockrl.data.franka3d.Franka3DGenerator`` or a user class with
the same methods: ``counts() keys() vocabulary() sample(rng) close()`` and a ``name``), then renders every
uncommitted scene of every part. Scene ``(part, i)`` always draws from ``scene_rng(seed, part, i)``, so the
arrays are byte-identical for any worker count and across interrupted-and-resumed runs, and a damaged chunk
(found by its checksum, :mod:`blockrl.data.integrity`) is regenerated exactly as it was.

Workers are ``spawn`` processes (fork would copy GL state); each builds its own scene once. Importing this
module imports ``blockrl`` first, which sets ``MUJOCO_GL`` and imports tensordict before any GL context.
"""
from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Mapping

import numpy as np

from blockrl.data.sampling import scene_rng
from blockrl.data.integrity import describe
from blockrl.data.storage import PARTS, DatasetError, DatasetWriter, generation_lock


def build_generator(cfg: Mapping):
    """Instantiate a scene generator from its config (a mapping with ``_target_``)."""
    from hydra.utils import instantiate
    from omegaconf import DictConfig, OmegaConf

    cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    if "_target_" not in cfg:
        raise ValueError(
            f"dataset config needs a _target_ (a generator class); got keys {sorted(cfg)}. "
            "Use dataset=franka3d or dataset=clevr3d"
        )
    try:
        return instantiate(cfg, _convert_="all")
    except Exception as e:  # noqa: BLE001 - hydra wraps errors deeply; name the config
        raise ValueError(f"could not build the dataset generator {cfg['_target_']}: {e}") from e


def full_config(cfg: Mapping) -> dict:
    """The config with the generator's defaults filled in: what the manifest records and fingerprints."""
    import inspect

    from hydra.utils import get_class
    from omegaconf import DictConfig, OmegaConf

    cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    if "_target_" not in cfg:
        return cfg
    try:
        cls = get_class(cfg["_target_"])
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"dataset _target_ {cfg['_target_']!r} cannot be imported: {e}") from e
    params = inspect.signature(cls).parameters
    unknown = [k for k in cfg if k != "_target_" and k not in params]
    if unknown:
        raise ValueError(f"unknown dataset config keys {unknown} for {cfg['_target_']}; allowed keys: {sorted(params)}")
    defaults = {k: p.default for k, p in params.items() if p.default is not inspect.Parameter.empty}
    full = {**defaults, **cfg}
    return json_safe(full)


def json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def sample_scene(generator, seed: int, part: str, index: int) -> dict[str, np.ndarray]:
    return generator.sample(scene_rng(seed, part, index))


_WORKER: dict = {}


def _init_worker(cfg: dict, seed: int) -> None:
    _WORKER["gen"] = build_generator(cfg)
    _WORKER["seed"] = seed


def _worker_sample(task: tuple[str, int]) -> dict[str, np.ndarray]:
    part, index = task
    return sample_scene(_WORKER["gen"], _WORKER["seed"], part, index)


def _check_scene(scene: dict, keys: dict, part: str, index: int) -> None:
    for k, (shape, dtype) in keys.items():
        if k not in scene:
            raise DatasetError(f"generator returned no {k!r} for {part} scene {index}")
        a = scene[k]
        if tuple(a.shape) != tuple(shape) or str(a.dtype) != str(dtype).replace("torch.", ""):
            raise DatasetError(
                f"generator returned {k!r} of shape {tuple(a.shape)} {a.dtype} for {part} scene {index}; "
                f"expected {tuple(shape)} {dtype}"
            )


def generate_dataset(
    dataset_cfg: Mapping,
    out,
    seed: int = 0,
    workers: int = 1,
    chunk_size: int = 16,
    overwrite: bool = False,
    max_scenes: int | None = None,
    progress: bool = True,
    log=None,
) -> dict:
    """Generate, resume or repair the dataset ``dataset_cfg`` in ``out``; returns counts, repairs and timing.

    Scenes are committed in chunks of ``chunk_size`` (a resumed dataset keeps the chunk size it was started
    with: it is the grid of its checksums). Rerunning on an existing dataset first checks every committed chunk
    and regenerates exactly the damaged ones (``repaired_chunks``: part, chunk, scenes ``[start, end)``, keys),
    byte-identically; healthy chunks are not rewritten. ``max_scenes`` stops after rendering that many scenes
    (repairs first; a time-sliced job; rerun to continue).
    ``log(metrics, step)`` (e.g. ``RunLogger.log``) is called after every committed chunk. Holds the
    directory's generation lock (:func:`blockrl.data.storage.generation_lock`) while it writes.
    """
    cfg = full_config(dataset_cfg)
    if workers < 1 or chunk_size < 1:
        raise ValueError(f"workers and chunk_size must be >= 1, got workers={workers}, chunk_size={chunk_size}")
    with generation_lock(out):
        return _generate(cfg, out, seed, workers, chunk_size, overwrite, max_scenes, progress, log)


def _tasks(writer: DatasetWriter, counts: Mapping[str, int], max_scenes) -> tuple[list, list[dict]]:
    """Scenes to render, ``(part, index)`` in order: each part's damaged chunks, then its uncommitted scenes."""
    repairs = describe(writer.damaged)
    tasks = []
    for p in PARTS:
        for r in repairs:
            if r["part"] == p:
                tasks += [(p, i) for i in range(*r["scenes"])]
        tasks += [(p, i) for i in range(writer.committed(p), counts[p])]
    if max_scenes is not None:
        tasks = tasks[: max(0, int(max_scenes))]
    return tasks, repairs


def _render(generator, writer, tasks, keys, cfg, seed, workers, out, progress, log, start) -> float | None:
    """Render ``tasks`` (in worker processes if ``workers > 1``) and commit them chunk by chunk on the grid.

    A chunk ends at a multiple of the writer's ``chunk_size``, at the first uncommitted scene, at a gap between
    tasks and at the end of a part, so that a repair never mixes with new scenes. Returns the first scene's time.
    """
    from tqdm.auto import tqdm

    counts = generator.counts()
    committed = {p: writer.committed(p) for p in PARTS}
    total = sum(counts.values())
    done_before = sum(committed.values())
    pool, first = None, None
    try:
        if workers > 1 and len(tasks) > 1:
            pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(cfg, int(seed)))
            results = pool.imap(_worker_sample, tasks, chunksize=1)
        else:
            results = (sample_scene(generator, seed, p, i) for p, i in tasks)
        bar = tqdm(total=total, initial=done_before, unit="scene", desc=f"{generator.name} -> {Path(out).name}",
                   disable=not progress, dynamic_ncols=True)
        buffer: list[dict] = []
        buffer_part, buffer_start = None, 0
        done = 0

        def commit():
            if buffer_start < committed[buffer_part]:
                writer.rewrite(buffer_part, buffer_start, buffer)
            else:
                writer.write(buffer_part, buffer_start, buffer)
            if log is not None:
                elapsed = time.perf_counter() - start
                log({"part": buffer_part, "committed": writer.committed(buffer_part), "seconds": elapsed,
                     "scenes_per_s": done / elapsed}, done_before + done)

        for (part, index), scene in zip(tasks, results):
            if first is None:
                first = time.perf_counter() - start  # worker start-up + the first scene
            _check_scene(scene, keys, part, index)
            if buffer and (part != buffer_part or index != buffer_start + len(buffer)
                           or index % writer.chunk_size == 0 or index == committed[part]):
                commit()
                buffer = []
            if not buffer:
                buffer_part, buffer_start = part, index
            buffer.append(scene)
            done += 1
            bar.update(1 if index >= committed[part] else 0)
        if buffer:
            commit()
        bar.close()
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    return first


def _generate(cfg, out, seed, workers, chunk_size, overwrite, max_scenes, progress, log) -> dict:
    generator = build_generator(cfg)
    try:
        keys, counts = generator.keys(), generator.counts()
        manifest = {"dataset": generator.name, "config": {"dataset": cfg, "seed": int(seed)},
                    "vocabulary": generator.vocabulary()}
        writer = DatasetWriter(out, manifest, counts, keys, overwrite=overwrite, chunk_size=chunk_size)
        tasks, repairs = _tasks(writer, counts, max_scenes)
        start = time.perf_counter()
        first = _render(generator, writer, tasks, keys, cfg, seed, workers, out, progress, log, start)
    finally:
        generator.close()
    seconds = time.perf_counter() - start
    complete = all(writer.committed(p) == counts[p] for p in PARTS)
    if complete and writer.manifest.get("status") != "complete":
        writer.finalize()
    rendered = set(tasks)  # repairs lie below the committed counts, so these are exactly the repaired scenes
    repaired = [r for r in repairs if all((r["part"], i) in rendered for i in range(*r["scenes"]))]
    unrepaired = [r for r in repairs if r not in repaired]
    bytes_per_scene = int(sum(int(np.prod(s)) * _itemsize(d) for s, d in keys.values()))
    return {
        "dataset": generator.name,
        "out": str(Path(out).resolve()),
        "counts": counts,
        "committed": {p: writer.committed(p) for p in PARTS},
        "complete": complete and not unrepaired,  # every scene committed and intact
        "resumed": writer.resumed,
        "generated_this_run": len(tasks),
        "repaired_chunks": repaired,
        "unrepaired_chunks": unrepaired,
        "resized_files": [[str(path), size] for path, size in writer.resized],
        "checksums_added": writer.upgraded,
        "chunk_size": writer.chunk_size,
        "seconds": seconds,
        "scenes_per_s": len(tasks) / seconds if tasks and seconds > 0 else None,
        "first_scene_seconds": first,
        # throughput once running (excludes worker start-up): what long runs see
        "steady_scenes_per_s": (len(tasks) - 1) / (seconds - first) if first is not None and len(tasks) > 1 and seconds > first else None,
        "workers": workers,
        "bytes_per_scene": bytes_per_scene,
        "fingerprint": writer.manifest["fingerprint"],
    }


def _itemsize(dtype) -> int:
    import torch

    return torch.empty((), dtype=dtype).element_size()

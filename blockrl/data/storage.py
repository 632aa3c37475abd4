"""On-disk dataset format: one TensorDict memmap per part plus ``manifest.json`` and ``progress.json``.

Layout of a dataset directory ``root``::

    root/manifest.json   generator version, full config, fingerprint, counts, keys (shape/dtype), vocabulary,
                         per-key sha256 checksums (once complete), status "generating" | "complete"
    root/progress.json   {"train": n, "test": m}: scenes committed so far, replaced atomically after each chunk
    root/train/          TensorDict.memmap (batch dim = scenes), preallocated at full size (sparse files)
    root/test/

A scene counts only once its chunk is written and ``progress.json`` says so: a crash between the two leaves
the scene uncommitted (it is regenerated, byte-identically, on resume), so a loader never sees a partial scene.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from tensordict import TensorDict

from blockrl.utils.io import atomic_write_json

GENERATOR_VERSION = 1
MANIFEST = "manifest.json"
PROGRESS = "progress.json"
PARTS: tuple[str, ...] = ("train", "test")
PART_IDS = {"train": 0, "test": 1}


class DatasetError(ValueError):
    """A dataset directory is missing, partial, corrupt or does not match what the caller expects."""


# --- key specifications --------------------------------------------------------------------------------------
def dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).replace("torch.", "")


def parse_dtype(name: str) -> torch.dtype:
    dtype = getattr(torch, name, None)
    if not isinstance(dtype, torch.dtype):
        raise DatasetError(f"unknown dtype {name!r} in manifest")
    return dtype


def keys_to_json(keys: Mapping[str, tuple[tuple[int, ...], torch.dtype]]) -> dict:
    """``{key: (per-scene shape, dtype)}`` -> JSON-able ``{key: {"shape": [...], "dtype": "uint8"}}``."""
    return {k: {"shape": list(shape), "dtype": dtype_name(dtype)} for k, (shape, dtype) in keys.items()}


def fingerprint(obj) -> str:
    """Stable hash of a JSON-able object (the content-defining config)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def tensor_checksum(t: torch.Tensor, chunk_bytes: int = 1 << 26) -> str:
    """sha256 of a tensor's raw bytes (C order), streamed so that a large memmap is not loaded at once."""
    arr = t.numpy() if isinstance(t, torch.Tensor) else np.asarray(t)
    flat = arr.reshape(-1).view(np.uint8) if arr.size else np.zeros(0, np.uint8)
    h = hashlib.sha256()
    for start in range(0, flat.size, chunk_bytes):
        h.update(flat[start:start + chunk_bytes].tobytes())
    return h.hexdigest()


def read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 - re-raised naming the file
        raise DatasetError(f"{path} is not valid JSON ({type(e).__name__}: {e})") from e


# --- writing ---------------------------------------------------------------------------------------------------
class DatasetWriter:
    """Creates or resumes a dataset directory and commits scenes chunk by chunk.

    ``manifest`` holds everything that defines the content (``fingerprint`` of it decides whether an existing
    directory may be resumed); ``counts`` and ``keys`` give the per-part sizes and per-scene key shapes.
    """

    def __init__(self, root, manifest: dict, counts: Mapping[str, int], keys: Mapping[str, tuple], overwrite=False):
        self.root = Path(root)
        self.counts = {p: int(counts[p]) for p in PARTS}
        self.keys = dict(keys)
        self.manifest = dict(manifest)
        self.manifest.update(
            generator_version=GENERATOR_VERSION,
            counts=self.counts,
            keys=keys_to_json(self.keys),
            status="generating",
        )
        self.manifest["fingerprint"] = fingerprint(
            {k: self.manifest[k] for k in ("generator_version", "config", "counts", "keys")}
        )
        self.resumed = self._prepare(overwrite)
        self.parts = {p: self._open_part(p) for p in PARTS}

    def _prepare(self, overwrite: bool) -> bool:
        path = self.root / MANIFEST
        if path.exists():
            old = read_json(path)
            if old.get("fingerprint") == self.manifest["fingerprint"]:
                if old.get("status") == "complete":
                    self.manifest = old
                return True
            if not overwrite:
                diff = _config_diff(old.get("config", {}), self.manifest.get("config", {}))
                raise DatasetError(
                    f"{self.root} holds a dataset of another config (fingerprint {old.get('fingerprint')} != "
                    f"{self.manifest['fingerprint']}; differences: {diff or 'generator version/counts/keys'}). "
                    "Choose another out=DIR or pass overwrite=true to replace it."
                )
            self._remove_dataset()
        elif self.root.exists() and any((self.root / p).exists() for p in PARTS) and not overwrite:
            raise DatasetError(f"{self.root} has {PARTS} folders but no {MANIFEST}; pass overwrite=true to replace them")
        elif overwrite:
            self._remove_dataset()
        self.root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.root / MANIFEST, self.manifest)
        atomic_write_json(self.root / PROGRESS, {p: 0 for p in PARTS})
        return False

    def _remove_dataset(self) -> None:
        for name in (MANIFEST, PROGRESS):
            (self.root / name).unlink(missing_ok=True)
        for p in PARTS:
            if (self.root / p).exists():
                shutil.rmtree(self.root / p)

    def _open_part(self, part: str) -> TensorDict:
        path = self.root / part
        n = self.counts[part]
        if (path / "meta.json").exists():
            td = TensorDict.load_memmap(path)
            if td.batch_size[0] == n:
                return td
            shutil.rmtree(path)
        td = TensorDict(batch_size=[n]).memmap_(path)
        for k, (shape, dtype) in self.keys.items():  # sparse files at full size: no RAM is needed up front
            td.make_memmap(k, (n, *shape), dtype=dtype)
        return td

    def committed(self, part: str) -> int:
        return int(read_json(self.root / PROGRESS).get(part, 0))

    def write(self, part: str, start: int, scenes: list[dict]) -> None:
        """Write ``scenes`` (dicts of numpy arrays) at ``start`` and commit them (``start`` must be the count)."""
        if start != self.committed(part):
            raise RuntimeError(f"non-contiguous write at {start} in {part}; committed {self.committed(part)}")
        td = self.parts[part]
        end = start + len(scenes)
        for k in self.keys:
            td[k][start:end] = torch.from_numpy(np.stack([s[k] for s in scenes]))
        progress = read_json(self.root / PROGRESS)
        progress[part] = end
        atomic_write_json(self.root / PROGRESS, progress)

    def finalize(self) -> dict:
        """Checksum every key and mark the manifest complete (once every part is fully committed)."""
        for p in PARTS:
            if self.committed(p) != self.counts[p]:
                raise RuntimeError(f"cannot finalize: {p} has {self.committed(p)}/{self.counts[p]} scenes")
        self.manifest["checksums"] = {
            p: {k: tensor_checksum(self.parts[p][k]) for k in self.keys} for p in PARTS
        }
        self.manifest["status"] = "complete"
        atomic_write_json(self.root / MANIFEST, self.manifest)
        return self.manifest


def _config_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<missing>"), new.get(k, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out[:8]


# --- reading ---------------------------------------------------------------------------------------------------
def read_manifest(root) -> dict:
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset directory {root} does not exist (generate it with blockrl-generate out={root})")
    path = root / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{root} has no {MANIFEST}: not a blockrl dataset, or its generation never started")
    manifest = read_json(path)
    for field in ("generator_version", "counts", "keys", "status", "config"):
        if field not in manifest:
            raise DatasetError(f"{path} lacks the field {field!r}")
    if manifest["generator_version"] != GENERATOR_VERSION:
        raise DatasetError(
            f"{root} was written by generator version {manifest['generator_version']}, this blockrl reads "
            f"version {GENERATOR_VERSION}; regenerate it with blockrl-generate"
        )
    return manifest


def load_dataset(root, part: str = "train", allow_partial: bool = False, verify: bool = False,
                 required_keys=("pixels", "cam_extrinsics", "cam_intrinsics", "segmentation", "object_factors",
                                "object_pos")) -> TensorDict:
    """The memmap TensorDict ``[S]`` of one part, after validating it against ``manifest.json``.

    Checks generator version, status/committed counts, keys, per-scene shapes and dtypes, and with
    ``verify=True`` the sha256 checksums. ``allow_partial=True`` returns the committed prefix of a dataset whose
    generation is unfinished. Raises :class:`DatasetError` naming what is wrong.
    """
    if part not in PARTS:
        raise DatasetError(f"unknown part {part!r}; allowed values are {list(PARTS)}")
    root = Path(root)
    manifest = read_manifest(root)
    expected = int(manifest["counts"][part])
    progress_path = root / PROGRESS
    committed = int(read_json(progress_path).get(part, 0)) if progress_path.exists() else 0
    if manifest["status"] != "complete":
        if not allow_partial:
            raise DatasetError(
                f"{root} is a partial dataset: generation is unfinished ({part}: {committed}/{expected} scenes "
                "committed). Rerun the same blockrl-generate command to resume, or pass allow_partial=True"
            )
        n = committed
    else:
        n = expected
        if committed != expected:
            raise DatasetError(f"{root}: manifest says complete but {PROGRESS} has {part} {committed}/{expected}")
    path = root / part
    if not (path / "meta.json").is_file():
        raise DatasetError(f"{root} lacks the memmap folder {part}/ (or its meta.json)")
    try:
        td = TensorDict.load_memmap(path)
    except Exception as e:  # noqa: BLE001 - re-raised naming the folder
        raise DatasetError(f"{path} could not be opened as a TensorDict memmap ({type(e).__name__}: {e})") from e
    keys = manifest["keys"]
    missing = [k for k in required_keys if k not in keys] + [k for k in keys if k not in td.keys()]
    if missing:
        raise DatasetError(f"{root}/{part} lacks keys {sorted(set(missing))}; it holds {sorted(td.keys())}")
    if td.batch_size[0] != expected:
        raise DatasetError(f"{root}/{part} holds {td.batch_size[0]} scenes, manifest counts {expected}")
    for k, spec in keys.items():
        t = td.get(k)
        if list(t.shape[1:]) != list(spec["shape"]):
            raise DatasetError(f"{root}/{part} key {k!r}: per-scene shape {list(t.shape[1:])}, manifest {spec['shape']}")
        if t.dtype != parse_dtype(spec["dtype"]):
            raise DatasetError(f"{root}/{part} key {k!r}: dtype {dtype_name(t.dtype)}, manifest {spec['dtype']}")
    td = td.select(*keys)
    if verify:
        if manifest["status"] != "complete":
            raise DatasetError(f"{root}: cannot verify checksums of an unfinished dataset")
        for k, want in manifest["checksums"][part].items():
            got = tensor_checksum(td.get(k))
            if got != want:
                raise DatasetError(f"{root}/{part} key {k!r} fails its checksum (data changed or corrupt)")
    return td[:n] if n != expected else td

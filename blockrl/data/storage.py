"""On-disk dataset format: one memmap file per key and part, plus ``manifest.json`` and ``progress.json``.

Layout of a dataset directory ``root``::

    root/manifest.json   generator version, full config, fingerprint, counts, keys (shape/dtype), vocabulary,
                         chunk_size, per-chunk crc32 checksums (once complete), status "generating" | "complete"
    root/progress.json   {"train": n, "test": m, "chunk_checksums": ...}: scenes committed so far and the
                         checksums of their chunks, replaced atomically after each chunk
    root/train/          <key>.memmap per key (raw C-order bytes, batch dim = scenes, preallocated at full size as
                         sparse files) and the TensorDict meta.json (so TensorDict.load_memmap also reads it)
    root/test/
    root/.generate.lock  "host pid" of the run writing now (one generator per directory; stale ones are taken over)

A scene counts only once its chunk is written and ``progress.json`` says so: a crash between the two leaves
the scene uncommitted (it is regenerated, byte-identically, on resume), so a loader never sees a partial scene.
Readers open the files read-only (private mappings: nothing a reader does reaches the disk) and check their sizes
and the chunk checksums (:mod:`blockrl.data.integrity`); the generator regenerates damaged chunks.
"""
from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import socket
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from tensordict import TensorDict

from blockrl.data import integrity as I
from blockrl.utils.errors import UserError
from blockrl.utils.io import atomic_write_json


GENERATOR_VERSION = 2  # 2: cameras framed closer (franka3d objects ~2x the pixels), franka3d area = spawn region
MANIFEST = "manifest.json"
PROGRESS = "progress.json"
LOCK = ".generate.lock"
PARTS: tuple[str, ...] = ("train", "test")
PART_IDS = {"train": 0, "test": 1}


class DatasetError(UserError, ValueError):
    """A dataset directory is missing, partial, corrupt or does not match what the caller expects.

    Its message is one line naming the file and what is wrong (the CLIs print it and exit with code 2).
    """


class DatasetWarning(UserWarning):
    """A dataset opens but is less protected than it could be (e.g. it has no per-chunk checksums)."""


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
    """sha256 of a tensor's raw bytes (C order), streamed: the whole-key checksum of datasets made before
    per-chunk checksums (``manifest["checksums"]``), still verified for them."""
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
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def generation_lock(root):
    """One generator per dataset directory: ``root/.generate.lock`` holds ``host pid`` while a run writes.

    A lock left by a dead process on this host is taken over (so a killed run can be resumed); a live one, or one
    from another host, raises :class:`DatasetError`.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK
    me = f"{socket.gethostname()} {os.getpid()}"
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                host, pid = path.read_text().split()
            except (FileNotFoundError, ValueError):
                host, pid = socket.gethostname(), "-1"  # vanished or half-written: treat as stale
            if host != socket.gethostname() or _pid_alive(int(pid)):
                raise DatasetError(
                    f"{root} is being generated by process {pid} on {host} (lock {path}); wait for it to finish, "
                    "or delete the lock file if that process is gone"
                ) from None
            path.unlink(missing_ok=True)  # stale lock of a killed run
            continue
        with os.fdopen(fd, "w") as f:
            f.write(me)
        break
    else:
        raise DatasetError(f"could not take the generation lock {path}")
    try:
        yield
    finally:
        if path.exists() and path.read_text() == me:
            path.unlink()


def numpy_dtype(dtype: torch.dtype) -> np.dtype:
    return torch.empty((), dtype=dtype).numpy().dtype


class DatasetWriter:
    """Creates or resumes a dataset directory, commits scenes chunk by chunk and repairs damaged chunks.

    ``manifest`` holds everything that defines the content (``fingerprint`` of it decides whether an existing
    directory may be resumed); ``counts`` and ``keys`` give the per-part sizes and per-scene key shapes.
    ``chunk_size`` is the commit unit and checksum grid of a new dataset; a resumed one keeps its own.

    On resume every file is brought to its exact size (a truncated file is zero-extended, a long one cut) and every
    committed chunk is checked against its checksum: :attr:`damaged` lists the chunks to regenerate with
    :meth:`rewrite`, :attr:`resized` the files whose size was wrong. A dataset made before per-chunk checksums
    gets them here (:attr:`upgraded`): computed from its bytes where its whole-key sha256 (or, unfinished, its
    sizes) vouch for them, otherwise left empty so that its chunks are regenerated.
    """

    def __init__(self, root, manifest: dict, counts: Mapping[str, int], keys: Mapping[str, tuple], overwrite=False,
                 chunk_size: int = 16):
        if int(chunk_size) < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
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
        # the checksum grid is not content: it stays out of the fingerprint
        self.manifest.update(chunk_size=int(chunk_size), checksum_algorithm=I.ALGORITHM)
        self.resumed = self._prepare(overwrite)
        self.upgraded = "chunk_size" not in self.manifest
        self.chunk_size = int(self.manifest.get("chunk_size") or chunk_size)
        self.arrays: dict[str, dict[str, np.ndarray]] = {}
        self.resized: list[tuple[Path, int | None]] = []
        resized_parts = set()
        for p in PARTS:
            self.arrays[p], fixed = self._open_part(p)
            self.resized += fixed
            if fixed:
                resized_parts.add(p)
        self.checksums = self._legacy_checksums(resized_parts) if self.upgraded else self._recorded_checksums()
        self.damaged: list[I.Damage] = []
        if self.resumed:
            for p in PARTS:
                self.damaged += I.verify_chunks(p, self.arrays[p], self.checksums[p], self.chunk_size,
                                                self.committed(p))

    def _prepare(self, overwrite: bool) -> bool:
        path = self.root / MANIFEST
        if path.exists():
            old = read_json(path)
            if old.get("fingerprint") == self.manifest["fingerprint"]:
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
        empty = I.empty_checksums(list(self.keys), self.counts, self.manifest["chunk_size"])
        atomic_write_json(self.root / PROGRESS, {**{p: 0 for p in PARTS}, "chunk_checksums": empty})
        return False

    def _remove_dataset(self) -> None:
        for name in (MANIFEST, PROGRESS):
            (self.root / name).unlink(missing_ok=True)
        for p in PARTS:
            if (self.root / p).exists():
                shutil.rmtree(self.root / p)

    def _open_part(self, part: str) -> tuple[dict[str, np.ndarray], list[tuple[Path, int | None]]]:
        """Writable memmaps of every key (the folder is created if missing; wrong file sizes are fixed)."""
        path = self.root / part
        n = self.counts[part]
        if not path.is_dir():
            td = TensorDict(batch_size=[n]).memmap_(path)
            for k, (shape, dtype) in self.keys.items():  # sparse files at full size: no RAM is needed up front
                td.make_memmap(k, (n, *shape), dtype=dtype)
        arrays, resized = {}, []
        for k, (shape, dtype) in self.keys.items():
            file, np_dtype = I.key_path(self.root, part, k), numpy_dtype(dtype)
            want = n * I.scene_bytes(shape, np_dtype.itemsize)
            size = file.stat().st_size if file.is_file() else None
            if size != want:
                with open(file, "ab"):
                    pass
                os.truncate(file, want)
                resized.append((file, size))
            arrays[k] = (np.memmap(file, mode="r+", dtype=np_dtype, shape=(n, *shape)) if want
                         else np.zeros((n, *shape), np_dtype))
        return arrays, resized

    def _recorded_checksums(self) -> dict:
        """The recorded per-chunk checksums; missing or malformed records count as none (those chunks regenerate)."""
        source = self.manifest if self.manifest.get("status") == "complete" else read_json(self.root / PROGRESS)
        where = self.root / (MANIFEST if source is self.manifest else PROGRESS)
        checksums = source.get("chunk_checksums")
        if not isinstance(checksums, Mapping) or I.check_entry_counts(
                checksums, list(self.keys), self.counts, self.chunk_size, where, PARTS):
            return I.empty_checksums(list(self.keys), self.counts, self.chunk_size)
        return copy.deepcopy(dict(checksums))

    def _legacy_checksums(self, resized_parts: set[str]) -> dict:
        """Per-chunk checksums for a dataset made without them (``None`` where its bytes cannot be vouched for)."""
        checksums = I.empty_checksums(list(self.keys), self.counts, self.chunk_size)
        complete = self.manifest.get("status") == "complete"
        for p in PARTS:
            trusted = p not in resized_parts
            if trusted and complete and "checksums" in self.manifest:
                want = self.manifest["checksums"].get(p, {})
                trusted = all(tensor_checksum(self.arrays[p][k]) == want.get(k) for k in self.keys)
            if trusted:
                n = self.committed(p)
                for k in self.keys:
                    I.extend_checksums(checksums[p][k], self.chunk_size, 0, I.as_rows(self.arrays[p][k][:n]))
        self.manifest.update(chunk_size=self.chunk_size, checksum_algorithm=I.ALGORITHM)
        if complete:
            self.manifest["chunk_checksums"] = copy.deepcopy(checksums)
        atomic_write_json(self.root / MANIFEST, self.manifest)
        self.checksums = checksums
        self._save_progress({})
        return checksums

    def committed(self, part: str) -> int:
        return int(read_json(self.root / PROGRESS).get(part, 0))

    def _save_progress(self, updates: Mapping[str, int]) -> None:
        """Commit: counts and checksums in one atomic replace (and the manifest's copy once complete)."""
        progress = read_json(self.root / PROGRESS)
        progress.update(updates)
        progress["chunk_checksums"] = self.checksums
        if self.manifest.get("status") == "complete" and self.manifest.get("chunk_checksums") != self.checksums:
            self.manifest["chunk_checksums"] = copy.deepcopy(self.checksums)
            atomic_write_json(self.root / MANIFEST, self.manifest)
        atomic_write_json(self.root / PROGRESS, progress)

    def write(self, part: str, start: int, scenes: list[dict]) -> None:
        """Write ``scenes`` (dicts of numpy arrays) at ``start`` and commit them (``start`` must be the count)."""
        if start != self.committed(part):
            raise RuntimeError(f"non-contiguous write at {start} in {part}; committed {self.committed(part)}")
        end = start + len(scenes)
        for k in self.keys:
            block = np.stack([s[k] for s in scenes])
            self.arrays[part][k][start:end] = block
            I.extend_checksums(self.checksums[part][k], self.chunk_size, start, I.as_rows(block))
        self._save_progress({part: end})

    def rewrite(self, part: str, start: int, scenes: list[dict]) -> None:
        """Overwrite the damaged keys of committed scenes from a chunk's first scene on (the repair).

        Every key's regenerated bytes must reproduce its recorded checksum; otherwise :class:`DatasetError` is
        raised before anything is written (another rendering stack than the one that made the dataset, or a
        damaged record). Only the keys of :attr:`damaged` in these chunks are written: healthy files stay untouched.
        """
        end, committed = start + len(scenes), self.committed(part)
        if start % self.chunk_size or end > committed:
            raise RuntimeError(f"rewrite of {part} scenes {start}-{end - 1} must start a chunk and stay below the "
                               f"{committed} committed scenes")
        blocks = {k: np.stack([s[k] for s in scenes]) for k in self.keys}
        fresh = {k: list(self.checksums[part][k]) for k in self.keys}
        for k, block in blocks.items():
            I.extend_checksums(fresh[k], self.chunk_size, start, I.as_rows(block))
            for c in range(start // self.chunk_size, I.num_chunks(end, self.chunk_size)):
                want = self.checksums[part][k][c]
                if want is not None and fresh[k][c] != want:
                    raise DatasetError(
                        f"{I.key_path(self.root, part, k)}: regenerated scenes {start}-{end - 1} give crc32 "
                        f"{fresh[k][c]} but chunk {c} recorded {want}: this blockrl/MuJoCo renders differently "
                        "from the one that made the dataset (or its checksum record is damaged); pass "
                        "overwrite=true to regenerate the whole dataset"
                    )
        damaged = {d.key for d in self.damaged if d.part == part and start <= d.start < end}
        for k in damaged:
            self.arrays[part][k][start:end] = blocks[k]
        if fresh != self.checksums[part]:  # entries that had no trusted checksum get one
            self.checksums[part] = fresh
            self._save_progress({})

    def finalize(self) -> dict:
        """Record the chunk checksums in the manifest and mark it complete (once every part is fully committed)."""
        for p in PARTS:
            if self.committed(p) != self.counts[p]:
                raise RuntimeError(f"cannot finalize: {p} has {self.committed(p)}/{self.counts[p]} scenes")
        self.manifest["chunk_checksums"] = copy.deepcopy(self.checksums)
        if "segmentation" in self.keys:  # how big the objects are (blockrl.data.stats)
            from blockrl.data.stats import pixel_shares

            self.manifest["pixel_shares"] = {
                p: pixel_shares(torch.from_numpy(np.asarray(self.arrays[p]["segmentation"]))) for p in PARTS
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


def _open_readonly(root: Path, part: str, key: str, spec: Mapping, n: int) -> torch.Tensor:
    """``[n, *shape]`` tensor on a private (copy-on-write) mapping of the key's file, after an exact size check.

    Writes to the tensor stay in this process; the file is opened read-only and never resized.
    """
    dtype = parse_dtype(spec["dtype"])
    shape = (n, *[int(s) for s in spec["shape"]])
    path = I.key_path(root, part, key)
    problem = I.size_problem(path, shape[1:], torch.empty((), dtype=dtype).element_size(), n, root)
    if problem:
        raise DatasetError(problem)
    numel = int(np.prod(shape, dtype=np.int64))
    if numel == 0:
        return torch.empty(shape, dtype=dtype)
    return torch.from_file(str(path), shared=False, size=numel, dtype=dtype).view(shape)


_VERIFIED: set = set()  # (files' identity) of parts verified in this process: reopening them costs nothing
_NOTED: set = set()


def _identity(root: Path, part: str, keys, n: int) -> tuple | None:
    """What a verification of this part vouches for: the files' sizes, mtimes and inodes.

    ``None`` (not cacheable) while a file was modified in the last seconds: a write within the filesystem's
    timestamp granularity could leave its mtime unchanged.
    """
    paths = [root / MANIFEST, root / PROGRESS, *[I.key_path(root, part, k) for k in keys]]
    stats = [(p.name, p.stat()) for p in paths if p.exists()]
    if any(abs(time.time() - s.st_mtime) < 2.0 for _, s in stats):
        return None
    return str(root.resolve()), part, n, tuple((name, s.st_size, s.st_mtime_ns, s.st_ino) for name, s in stats)


def _recorded(manifest: dict, progress: dict, root: Path) -> tuple[dict | None, int | None]:
    """The chunk checksums and chunk size that cover the committed scenes (``None`` for older datasets)."""
    if "chunk_size" not in manifest:
        return None, None
    complete = manifest["status"] == "complete"
    where = root / (MANIFEST if complete else PROGRESS)
    checksums = (manifest if complete else progress).get("chunk_checksums")
    chunk_size = manifest["chunk_size"]
    if not isinstance(chunk_size, int) or chunk_size < 1 or not isinstance(checksums, Mapping):
        raise DatasetError(f"{where}: chunk_checksums missing or malformed (chunk_size {chunk_size!r}); "
                           f"{I.REPAIR_HINT.format(root=root)}")
    problem = I.check_entry_counts(checksums, list(manifest["keys"]), manifest["counts"], chunk_size, where, PARTS)
    if problem:
        raise DatasetError(f"{problem}; {I.REPAIR_HINT.format(root=root)}")
    return checksums, chunk_size


def _note_legacy(root: Path) -> None:
    if str(root.resolve()) not in _NOTED:
        _NOTED.add(str(root.resolve()))
        warnings.warn(DatasetWarning(
            f"{root} has no per-chunk checksums (made by an older blockrl): only file sizes (and whole-key sha256 "
            f"with verify) are checked; rerun the blockrl-generate command that made it (out={root}) to add them"
        ), stacklevel=3)


def _verify(root: Path, part: str, manifest: dict, progress: dict, tensors: dict, n: int) -> None:
    """Raise :class:`DatasetError` (one line) for the first damaged chunk among the first ``n`` scenes."""
    checksums, chunk_size = _recorded(manifest, progress, root)
    if checksums is None:
        _note_legacy(root)
        if manifest["status"] == "complete" and "checksums" in manifest:
            for k, want in manifest["checksums"][part].items():
                if tensor_checksum(tensors[k]) != want:
                    raise DatasetError(f"{I.key_path(root, part, k)} fails its sha256 checksum (key {k!r}: corrupt "
                                       f"or changed since generation); {I.REPAIR_HINT.format(root=root)}")
        return
    identity = _identity(root, part, tensors, n)
    if identity is not None and identity in _VERIFIED:
        return
    arrays = {k: t.numpy() for k, t in tensors.items()}
    damage = I.verify_chunks(part, arrays, checksums[part], chunk_size, n)
    if damage:
        more = f" ({len(damage) - 1} more damaged chunk(s) in {part}/)" if len(damage) > 1 else ""
        raise DatasetError(f"{damage[0].line(root)}{more}; {I.REPAIR_HINT.format(root=root)}")
    if identity is not None:
        _VERIFIED.add(identity)


def load_dataset(root, part: str = "train", allow_partial: bool = False, verify: bool = True,
                 required_keys=("pixels", "cam_extrinsics", "cam_intrinsics", "segmentation", "object_factors",
                                "object_pos")) -> TensorDict:
    """The TensorDict ``[S]`` of one part, opened read-only after validating it against ``manifest.json``.

    Checks generator version, status/committed counts, keys, and that every key's file has exactly the size its
    shape, dtype and scene count give (always: it costs a ``stat``). ``verify`` (default) also checks the crc32
    of every committed chunk: about one read of the data (a 440 MB scale=small train part in well under a
    second once cached), done once per process for unchanged files. ``verify=False`` skips only that.
    ``allow_partial=True`` returns the committed prefix of a dataset whose generation is unfinished. The
    tensors map the files privately: writing to them never reaches the disk. Raises :class:`DatasetError`, whose
    message is one line naming the file and what is wrong.
    """
    if part not in PARTS:
        raise DatasetError(f"unknown part {part!r}; allowed values are {list(PARTS)}")
    root = Path(root)
    manifest = read_manifest(root)
    expected = int(manifest["counts"][part])
    progress_path = root / PROGRESS
    progress = read_json(progress_path) if progress_path.exists() else {}
    committed = int(progress.get(part, 0))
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
    if not (root / part).is_dir():
        raise DatasetError(f"{root} lacks the memmap folder {part}/; {I.REPAIR_HINT.format(root=root)}")
    keys = manifest["keys"]
    missing = [k for k in required_keys if k not in keys]
    if missing:
        raise DatasetError(f"{root}/{part} lacks keys {sorted(set(missing))}; it holds {sorted(keys)}")
    tensors = {k: _open_readonly(root, part, k, spec, expected) for k, spec in keys.items()}
    if verify:
        _verify(root, part, manifest, progress, tensors, n)
    elif _recorded(manifest, progress, root)[0] is None:
        _note_legacy(root)
    td = TensorDict(tensors, batch_size=[expected])
    return td[:n] if n != expected else td

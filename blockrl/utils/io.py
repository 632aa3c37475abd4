"""Output folders, atomic writes and checkpoints shared by every entry point.

An output folder that holds a run (:data:`RUN_FILES`: a finished run's ``metrics.json``, a ``checkpoint.pt``, or
the :data:`MARKER` every tool writes when it starts) is never written into by accident: :func:`guard_out` asks
for ``resume=true`` (continue it) or ``overwrite=true`` (empty it first, only for a run of the same tool). Torch is
imported only by the functions that need it, so importing this module is cheap.
"""
from __future__ import annotations

import io
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from blockrl.utils.errors import CheckpointError, ConfigError, MissingCheckpointError, OutputError

MARKER = ".blockrl-run"  # JSON {tool, started, argv}: a tool started a run in this folder
RUN_FILES = ("metrics.json", "checkpoint.pt", MARKER)  # any of these: the folder holds a run
# what an interrupted atomic write leaves: ".<name>.<8 random characters>.tmp" (tempfile.mkstemp)
STALE_TMP = re.compile(r"\..+\.[A-Za-z0-9_]{8}\.tmp")


def _out_path(out: str | os.PathLike | None) -> Path:
    if out is None or str(out) in ("", "???"):
        raise OutputError("out=DIR is required: the folder where this command writes its results")
    path = Path(out).expanduser().resolve()
    if path.exists() and not path.is_dir():
        raise OutputError(f"out={out} is a file, not a folder: give out= a folder (new or a run of this tool)")
    return path


def prepare_out(out: str | os.PathLike | None) -> Path:
    """The entry point's output folder (``out=DIR``), created if missing; a file there is an error.

    The resume/overwrite rules are :func:`guard_out`'s, applied by :func:`blockrl.utils.cli.hydra_main` before
    the tool starts."""
    path = _out_path(out)
    path.mkdir(parents=True, exist_ok=True)
    return path


def run_tool(path: str | os.PathLike) -> str | None:
    """The tool whose run ``path`` holds: ``"train"``, ... (its marker), ``"?"`` for a run without a marker,
    ``None`` when the folder holds no run."""
    path = Path(path)
    if not path.is_dir() or not any((path / f).exists() for f in RUN_FILES):
        return None
    try:
        return str(json.loads((path / MARKER).read_text()).get("tool") or "?")
    except (OSError, ValueError, AttributeError):
        return _hydra_job_name(path) or "?"


def _hydra_job_name(path: Path) -> str | None:
    """The tool of a run written before markers existed: the job name Hydra recorded in ``.hydra/hydra.yaml``."""
    try:
        text = (path / ".hydra" / "hydra.yaml").read_text()
    except OSError:
        return None
    found = re.search(r"^  job:\n(?:    .*\n)*?    name: (\w+)$", text, re.MULTILINE)
    return found.group(1) if found else None


def nested_runs(path: Path, tool: str) -> list[Path]:
    """Folders below ``path`` that hold another tool's run (``runs/rl/eval`` inside ``runs/rl``)."""
    return sorted(p for p in Path(path).rglob("*") if p.is_dir() and run_tool(p) not in (None, tool))


def guard_out(out, tool: str, *, resume: bool = False, overwrite: bool = False,
              resume_file: str | None = None, keep: tuple[str, ...] = ()) -> tuple[Path, bool]:
    """Check that ``tool`` may write into ``out`` as asked, before anything is written; return ``(path, existed)``.

    - ``out`` is a file: refused.
    - the folder holds a run of another tool: refused, whatever the flags (``overwrite`` would destroy it).
    - it holds a run of this tool: needs ``resume=true`` or ``overwrite=true`` (the folder is emptied, but for
      the names in ``keep``; refused while it holds other tools' runs, or when no marker or Hydra record names
      the run's tool).
    - ``resume=true`` (tools with ``resume_file``) needs ``out/<resume_file>``: nothing to resume is refused.
    Passing the guard removes temporary files that an interrupted atomic write left (:data:`STALE_TMP`).
    Nothing is created: the tool creates the folder (:func:`prepare_out`) when it starts writing.
    """
    path = _out_path(out)
    owner = run_tool(path)
    prog = f"blockrl-{tool}"
    if resume and overwrite:
        raise ConfigError("resume=true overwrite=true: choose one (continue the run, or replace it)")
    if owner not in (None, "?", tool):
        raise OutputError(f"out={out} holds a blockrl-{owner} run; {prog} does not write into it: choose another out=")
    if owner == "?" and overwrite:  # a run no marker or Hydra record names: continuing it is fine, emptying it not
        raise OutputError(f"overwrite=true: out={out} holds a run of an unknown blockrl tool; remove it yourself or "
                          "choose another out=")
    if resume and resume_file is not None and not (path / resume_file).is_file():
        what = "does not exist" if not path.exists() else f"has no {resume_file}"
        raise OutputError(f"resume=true but out={out} {what}: nothing to resume (drop resume=true to start a run)")
    if owner is not None and not resume and not overwrite:
        state = "a finished" if (path / "metrics.json").is_file() else "a started"
        flags = "resume=true to continue it or overwrite=true" if resume_file else "overwrite=true"
        raise OutputError(f"out={out} holds {state} {prog} run; pass {flags} to replace it, or choose another out=")
    existed = path.exists()
    if owner is not None and overwrite:
        inner = nested_runs(path, tool)
        if inner:
            names = ", ".join(str(p.relative_to(path)) for p in inner[:3])
            raise OutputError(f"overwrite=true: out={out} also holds {len(inner)} run(s) of other tools ({names}); "
                              "move them out first or choose another out=")
        empty_folder(path, keep=keep)
    if existed:
        remove_stale_tmp(path)
    return path, existed


def empty_folder(path: Path, keep: tuple[str, ...] = ()) -> None:
    """Remove everything inside ``path`` but the names in ``keep`` (``overwrite=true``)."""
    for p in path.iterdir():
        if p.name in keep:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def remove_stale_tmp(path: Path) -> list[Path]:
    """Delete the temporary files of interrupted atomic writes in ``path`` and its subfolders, except inside
    subfolders that hold a run of their own (``runs/rl/eval`` may be writing right now); return them."""
    found = []
    for root, dirs, files in os.walk(path):
        dirs[:] = [d for d in dirs if run_tool(Path(root) / d) is None]  # another run's files are its own
        found += [Path(root) / f for f in files if STALE_TMP.fullmatch(f)]
    for p in found:
        p.unlink(missing_ok=True)
    return found


def write_marker(path: Path, tool: str, argv: list[str] | None = None) -> Path:
    """Record in ``path/.blockrl-run`` that ``tool`` started a run there (kept when a run resumes)."""
    marker = path / MARKER
    if not marker.exists():
        info = {"tool": tool, "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "argv": list(argv or sys.argv)}
        atomic_write_json(marker, info)
    return marker


def _umask() -> int:
    """The process umask, read without changing it where /proc allows."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write to a temporary file beside ``path`` and rename it over, so readers never see a partial file. The
    file gets the permissions a plain ``open()`` would give (``0o666 & ~umask``; mkstemp alone gives 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n").encode())


def _json_default(o: Any):
    if hasattr(o, "tolist"):  # torch tensors, numpy arrays and scalars
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_metrics(out: str | os.PathLike, metrics: dict, name: str = "metrics.json") -> Path:
    """Write (atomically) ``out/metrics.json``, the final figures of an entry point."""
    path = Path(out) / name
    atomic_write_json(path, metrics)
    return path


CHECKPOINT_MAGIC = b"BLOCKRL-CKPT\x01"  # then the crc32 of the rest (4 bytes, little-endian), then torch.save's bytes


def save_checkpoint(path: str | os.PathLike, state: dict) -> None:
    """Atomically save a checkpoint dict (tensors, plain Python containers, strings and numbers only) behind a
    header with the crc32 of its bytes, so that :func:`load_checkpoint` refuses a file with any byte changed (the
    zip ``torch.save`` writes does not check what ``torch.load`` reads). Read them with :func:`load_checkpoint`."""
    import zlib

    import torch

    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    atomic_write_bytes(path, CHECKPOINT_MAGIC + zlib.crc32(payload).to_bytes(4, "little") + payload)


def _checkpoint_payload(path: Path) -> bytes:
    """The ``torch.save`` bytes of a checkpoint file, its checksum verified (files without the header, written
    before checksums, are returned unchecked)."""
    import zlib

    data = path.read_bytes()
    if not data.startswith(CHECKPOINT_MAGIC):
        return data
    start = len(CHECKPOINT_MAGIC) + 4
    recorded = int.from_bytes(data[len(CHECKPOINT_MAGIC):start], "little")
    if len(data) < start or zlib.crc32(data[start:]) != recorded:
        raise CheckpointError(f"{path} is damaged: its bytes do not match the checksum written with it "
                              f"(truncated or changed; {len(data):,} bytes); use another checkpoint")
    return data[start:]


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Load a checkpoint with ``weights_only=True``. A missing file raises :class:`MissingCheckpointError`; a file
    that is not a checkpoint (random bytes, truncated, JSON, a tensor) raises :class:`CheckpointError`, one line
    ``<path> is not a blockrl checkpoint (...)``."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise MissingCheckpointError(f"checkpoint {path} does not exist")
    payload = _checkpoint_payload(path)
    try:
        state = torch.load(io.BytesIO(payload), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure to unpickle means: not a checkpoint we wrote
        reason = str(e).strip().splitlines()[0][:200] if str(e).strip() else ""
        raise CheckpointError(f"{path} is not a blockrl checkpoint ({type(e).__name__}{': ' if reason else ''}"
                              f"{reason})") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} is not a blockrl checkpoint (it holds a {type(state).__name__}, "
                              f"not a dict)")
    return state


def resolve_device(name):
    """``auto`` (CUDA when there is one, else CPU), ``cpu``, ``cuda`` or ``cuda:N``; asking for CUDA on a machine
    without it is a :class:`ConfigError` rather than a crash deep in a run."""
    import torch

    name = str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device={name}: CUDA is not available on this machine; use device=cpu or device=auto")
    try:
        return torch.device(name)
    except RuntimeError as e:
        raise ConfigError(f"device={name}: not a device; use auto, cpu, cuda or cuda:N") from e

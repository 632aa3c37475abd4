"""Dataset integrity: exact file sizes and per-chunk crc32 checksums, all checked without writing a byte.

The generator commits scenes in chunks of ``chunk_size`` on a fixed grid (chunk ``c`` holds scenes
``[c*chunk_size, (c+1)*chunk_size)`` of its part). A key's file ``part/<key>.memmap`` is scene-major C order, so a
chunk of a key is one contiguous byte range, and the generator records its crc32 as 8 hex digits in
``chunk_checksums[part][key][c]`` (in ``progress.json`` with every commit, in ``manifest.json`` once complete).
The last, partially committed chunk of an unfinished part records the crc32 of its committed prefix, which the
next commit continues (crc32 is incremental), so every committed scene is covered at all times. ``None`` marks a
chunk without a trusted checksum: it counts as damaged.

crc32 (zlib) hashes at several GB/s, so verifying a whole dataset costs about as much as reading it once; it
detects every burst error up to 32 bits and any other accidental change with probability 1 - 2**-32 per chunk.
"""
from __future__ import annotations

import os
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

ALGORITHM = "crc32"
REPAIR_HINT = "rerun the blockrl-generate command that made it (out={root}) to repair it"


def key_path(root, part: str, key: str) -> Path:
    """The memmap file of one key of one part."""
    return Path(root) / part / f"{key}.memmap"


def num_chunks(n: int, chunk_size: int) -> int:
    return -(-int(n) // int(chunk_size))


def chunk_range(chunk: int, chunk_size: int, n: int) -> tuple[int, int]:
    """Scenes ``[start, end)`` of ``chunk`` among ``n`` scenes."""
    return chunk * chunk_size, min((chunk + 1) * chunk_size, n)


def scene_bytes(shape: Sequence[int], itemsize: int) -> int:
    return int(np.prod(shape, dtype=np.int64)) * int(itemsize)


def size_problem(path: Path, shape: Sequence[int], itemsize: int, n: int, root) -> str | None:
    """One line saying what is wrong with the size of ``path`` (``None`` when it holds exactly ``n`` scenes)."""
    want = n * scene_bytes(shape, itemsize)
    if not path.is_file():
        return f"{path} is missing ({n} scenes of {list(shape)} need {want:,} bytes); {REPAIR_HINT.format(root=root)}"
    size = path.stat().st_size
    if size == want:
        return None
    what = "truncated" if size < want else "longer than the manifest says"
    return (f"{path} has {size:,} bytes but its {n} scenes of {list(shape)} x {itemsize}-byte items need {want:,} "
            f"({what}); {REPAIR_HINT.format(root=root)}")


def as_rows(array: np.ndarray) -> np.ndarray:
    """``[n, bytes per scene]`` uint8 view of a C-contiguous scene-major array (no copy)."""
    a = np.ascontiguousarray(array)
    return a.reshape(a.shape[0], -1).view(np.uint8) if a.size else np.zeros((a.shape[0], 0), np.uint8)


def crc_hex(rows: np.ndarray, previous: str | None = None) -> str:
    """crc32 of ``rows``' bytes as 8 hex digits, continuing ``previous`` (the crc of the bytes before them)."""
    start = int(previous, 16) if previous else 0
    return f"{zlib.crc32(np.ascontiguousarray(rows).reshape(-1), start):08x}"


def extend_checksums(entries: list, chunk_size: int, start: int, rows: np.ndarray) -> None:
    """Update ``entries`` (one per chunk) for ``rows`` = the bytes of scenes ``start..``, just written.

    A chunk that ``start`` enters in the middle continues its recorded crc (its earlier scenes are committed);
    a chunk entered at its first scene starts afresh.
    """
    i, m = 0, rows.shape[0]
    while i < m:
        index = start + i
        c = index // chunk_size
        take = min(m - i, (c + 1) * chunk_size - index)
        entries[c] = crc_hex(rows[i:i + take], None if index == c * chunk_size else entries[c])
        i += take


@dataclass(frozen=True)
class Damage:
    """A chunk of one key whose bytes do not match the recorded checksum (or that has none)."""

    part: str
    key: str
    chunk: int
    start: int
    end: int
    reason: str

    def line(self, root) -> str:
        return (f"{key_path(root, self.part, self.key)}: scenes {self.start}-{self.end - 1} (chunk {self.chunk}) "
                f"{self.reason}")


def _workers() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def verify_chunks(part: str, arrays: Mapping[str, np.ndarray], checksums: Mapping[str, Sequence],
                  chunk_size: int, committed: int) -> list[Damage]:
    """Every damaged chunk among the first ``committed`` scenes of ``part`` (read-only; threads hash in parallel).

    ``arrays`` maps each key to its ``[S, ...]`` array (a read-only memmap); ``checksums[key]`` is its recorded
    per-chunk list. zlib releases the GIL while hashing, so the threads use several cores.
    """
    tasks = []
    for key, array in arrays.items():
        rows = as_rows(array)
        entries = checksums.get(key)
        for c in range(num_chunks(committed, chunk_size)):
            start, end = chunk_range(c, chunk_size, committed)
            want = entries[c] if entries is not None and c < len(entries) else None
            tasks.append((key, c, start, end, rows, want))

    def check(task) -> Damage | None:
        key, c, start, end, rows, want = task
        if want is None:
            return Damage(part, key, c, start, end, "has no recorded checksum")
        got = crc_hex(rows[start:end])
        if got != want:
            return Damage(part, key, c, start, end, f"fails its {ALGORITHM} checksum ({got} != {want}): the bytes "
                                                    "changed after generation (corrupt or overwritten)")
        return None

    if len(tasks) <= 1:
        found = [check(t) for t in tasks]
    else:
        with ThreadPoolExecutor(min(_workers(), len(tasks))) as pool:
            found = list(pool.map(check, tasks))
    return [d for d in found if d is not None]


def check_entry_counts(checksums: Mapping, keys: Sequence[str], counts: Mapping[str, int], chunk_size: int,
                       where: Path, parts: Sequence[str]) -> str | None:
    """One line naming the first malformed list of ``chunk_checksums`` (``None`` when all are well formed)."""
    for part in parts:
        per_key = checksums.get(part)
        if not isinstance(per_key, Mapping):
            return f"{where}: chunk_checksums has no entry for part {part!r}"
        want = num_chunks(counts[part], chunk_size)
        for key in keys:
            entries = per_key.get(key)
            if not isinstance(entries, list) or len(entries) != want:
                got = len(entries) if isinstance(entries, list) else type(entries).__name__
                return f"{where}: chunk_checksums[{part!r}][{key!r}] has {got} entries, {want} chunks expected"
    return None


def empty_checksums(keys: Sequence[str], counts: Mapping[str, int], chunk_size: int) -> dict:
    """``{part: {key: [None] * chunks}}``: nothing committed yet."""
    return {p: {k: [None] * num_chunks(n, chunk_size) for k in keys} for p, n in counts.items()}


def describe(damage: Sequence[Damage]) -> list[dict]:
    """Damaged chunks grouped by ``(part, chunk)``: ``[{part, chunk, scenes: [start, end], keys: [...]}]``."""
    groups: dict[tuple[str, int], dict] = {}
    for d in damage:
        g = groups.setdefault((d.part, d.chunk), {"part": d.part, "chunk": d.chunk, "scenes": [d.start, d.end],
                                                   "keys": []})
        g["keys"].append(d.key)
    return [groups[k] for k in sorted(groups, key=lambda pc: (pc[0] != "train", pc[1]))]

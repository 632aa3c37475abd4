"""Which slot is what: the contract between encoders and policies, and the ``layout.json`` that carries it.

``blockrl-analyze`` writes the layout it finds (the position blocks) to ``OUT/layout.json`` in its own output
folder; ``blockrl-train encoder.layout=OUT`` reads it back (:func:`read_layout_file`).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

LAYOUT_FILE = "layout.json"


@dataclass(frozen=True)
class SlotLayout:
    """Slot roles of a scene model's output ``slots [B, N, D]``.

    Policies read this instead of hard-coding indices. ``num_blocks`` is M (object slots are M blocks of
    ``D // M``); ``None`` means unstructured slots. ``position_blocks`` are the block indices that carry position
    (found by DCI analysis or known for the state encoder); the Block Transformer matches objects on the others.
    """

    num_slots: int
    slot_dim: int
    background: tuple[int, ...] = (0,)
    agent: tuple[int, ...] = (1,)
    objects: tuple[int, ...] = ()
    num_blocks: int | None = None
    position_blocks: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        roles = list(self.background) + list(self.agent) + list(self.objects)
        if sorted(roles) != sorted(set(roles)) or any(not 0 <= i < self.num_slots for i in roles):
            raise ValueError(f"slot roles must be distinct indices in [0, {self.num_slots}): {self}")
        if self.num_blocks is not None:
            if self.num_blocks < 1 or self.slot_dim % self.num_blocks:
                raise ValueError(f"slot_dim {self.slot_dim} is not divisible into {self.num_blocks} blocks")
            bad = [b for b in self.position_blocks if not 0 <= b < self.num_blocks]
            if bad:
                raise ValueError(f"position_blocks {bad} outside [0, {self.num_blocks})")
        elif self.position_blocks:
            raise ValueError("position_blocks given for a layout without blocks")

    @property
    def block_dim(self) -> int | None:
        return None if self.num_blocks is None else self.slot_dim // self.num_blocks

    @property
    def static_blocks(self) -> tuple[int, ...]:
        """Blocks that do not carry position: what Hungarian matching of current and goal objects uses."""
        if self.num_blocks is None:
            return ()
        return tuple(b for b in range(self.num_blocks) if b not in self.position_blocks)

    def with_position_blocks(self, blocks) -> "SlotLayout":
        return SlotLayout(**{**asdict(self), "position_blocks": tuple(int(b) for b in blocks)})

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SlotLayout":
        d = dict(d)
        for k in ("background", "agent", "objects", "position_blocks"):
            if k in d:
                d[k] = tuple(int(i) for i in d[k])
        return cls(**d)


def write_layout_file(out_dir: str | os.PathLike, layout: SlotLayout, analysis: dict) -> Path:
    """Write ``out_dir/layout.json``: ``{"layout": layout.to_dict(), "analysis": analysis}`` (atomically)."""
    from blockrl.utils.io import atomic_write_json

    path = Path(out_dir) / LAYOUT_FILE
    atomic_write_json(path, {"layout": layout.to_dict(), "analysis": analysis})
    return path


def read_layout_file(path: str | os.PathLike) -> tuple[SlotLayout, dict]:
    """``(layout, analysis)`` from a ``layout.json`` or the analysis folder holding one; clear errors otherwise."""
    path = Path(path).expanduser()
    file = path if path.suffix == ".json" else path / LAYOUT_FILE
    if not file.is_file():
        raise FileNotFoundError(f"layout file {file} does not exist: pass the output folder of a blockrl-analyze run "
                                f"(or its {LAYOUT_FILE})")
    try:
        data = json.loads(file.read_text())
        return SlotLayout.from_dict(data["layout"]), dict(data.get("analysis") or {})
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"layout file {file} is not a blockrl-analyze layout ({type(e).__name__}: {e})") from e

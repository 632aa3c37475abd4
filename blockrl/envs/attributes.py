"""Object attribute vocabulary and the attribute splits of the paper's Fig. 4.

Factor ids are stable: they index the tuples below and are what ``object_factors`` stores, column order
``FACTOR_NAMES`` = (shape, size, color[, material]). Never reorder these tuples; append only.

Splits (which shape-color combinations may spawn):
- ``train`` / ``id``: the training combinations (every shape and every training color appears, but a configured
  set of shape-color pairs is held out).
- ``cg``: only held-out pairs (seen shapes and seen colors, novel in combination).
- ``cg_same_color``: held-out pairs, and two of the objects share one color.
- ``ood``: the unseen colors, any shape.
Sizes are free in every split.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

SHAPES: tuple[str, ...] = ("cube", "cylinder", "cone", "sphere")
ENV_SHAPES: tuple[str, ...] = ("cube", "cylinder", "cone")  # the push task and franka3d
CLEVR_SHAPES: tuple[str, ...] = ("cube", "cylinder", "sphere")

SIZES: tuple[str, ...] = ("small", "large")
# Half-extent (metres) of an object of each size: a cube of "small" is 0.035 m wide as in ECRL.
SIZE_HALF_EXTENT: dict[str, float] = {"small": 0.0175, "large": 0.025}

# name -> RGB in [0, 1]. The first 9 are training colors, the last 6 are never seen in training.
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.86, 0.13, 0.13),
    "green": (0.16, 0.70, 0.22),
    "blue": (0.16, 0.30, 0.86),
    "yellow": (0.95, 0.85, 0.15),
    "purple": (0.55, 0.20, 0.75),
    "cyan": (0.15, 0.80, 0.85),
    "orange": (0.98, 0.55, 0.10),
    "brown": (0.50, 0.30, 0.15),
    "gray": (0.50, 0.50, 0.50),
    # unseen (OOD) colors
    "pink": (1.00, 0.55, 0.75),
    "lime": (0.65, 0.95, 0.25),
    "navy": (0.05, 0.08, 0.40),
    "teal": (0.00, 0.45, 0.42),
    "olive": (0.45, 0.45, 0.05),
    "maroon": (0.45, 0.05, 0.12),
}
COLOR_NAMES: tuple[str, ...] = tuple(COLORS)
TRAIN_COLORS: tuple[str, ...] = COLOR_NAMES[:9]
UNSEEN_COLORS: tuple[str, ...] = COLOR_NAMES[9:]

MATERIALS: tuple[str, ...] = ("matte", "glossy")  # clevr3d only

# Segmentation ids every scene writes and every reader uses: 0 background, 1 agent (robot), OBJECT_ID_OFFSET + i
# object i (clevr3d never writes the agent id).
BACKGROUND_ID, AGENT_ID, OBJECT_ID_OFFSET = 0, 1, 2

FACTOR_NAMES: tuple[str, ...] = ("shape", "size", "color")
CLEVR_FACTOR_NAMES: tuple[str, ...] = ("shape", "size", "color", "material")

# Held-out (shape, color) pairs for compositional generalisation: each training color loses one shape, each
# shape loses three colors, so every factor value is still seen in training.
DEFAULT_HELDOUT_PAIRS: tuple[tuple[str, str], ...] = (
    ("cube", "green"), ("cube", "purple"), ("cube", "brown"),
    ("cylinder", "red"), ("cylinder", "yellow"), ("cylinder", "gray"),
    ("cone", "blue"), ("cone", "cyan"), ("cone", "orange"),
)

SPLITS: tuple[str, ...] = ("train", "id", "cg", "cg_same_color", "ood")


def _check_names(kind: str, names: Sequence[str], allowed: Sequence[str]) -> None:
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ValueError(f"unknown {kind} {bad}; allowed values are {list(allowed)}")


def shape_id(name: str) -> int:
    _check_names("shape", [name], SHAPES)
    return SHAPES.index(name)


def size_id(name: str) -> int:
    _check_names("size", [name], SIZES)
    return SIZES.index(name)


def color_id(name: str) -> int:
    _check_names("color", [name], COLOR_NAMES)
    return COLOR_NAMES.index(name)


@dataclass(frozen=True)
class ObjectSpec:
    """One object's attributes, by name."""

    shape: str
    size: str
    color: str
    material: str = "matte"

    def factors(self, with_material: bool = False) -> list[int]:
        ids = [shape_id(self.shape), size_id(self.size), color_id(self.color)]
        if with_material:
            ids.append(MATERIALS.index(self.material))
        return ids

    @property
    def rgb(self) -> tuple[float, float, float]:
        return COLORS[self.color]

    @property
    def half_extent(self) -> float:
        return SIZE_HALF_EXTENT[self.size]


class AttributeSampler:
    """Samples object attribute sets for one split.

    ``heldout_pairs`` come from config (``env.heldout_pairs``); ``shapes`` restricts the shape vocabulary.
    """

    def __init__(
        self,
        split: str = "train",
        shapes: Sequence[str] = ENV_SHAPES,
        heldout_pairs: Sequence[Sequence[str]] = DEFAULT_HELDOUT_PAIRS,
        sizes: Sequence[str] = SIZES,
    ) -> None:
        _check_names("split", [split], SPLITS)
        _check_names("shape", shapes, SHAPES)
        _check_names("size", sizes, SIZES)
        pairs = [tuple(p) for p in heldout_pairs]
        for p in pairs:
            if len(p) != 2:
                raise ValueError(f"held-out pair {p!r} must be (shape, color)")
            _check_names("shape", [p[0]], SHAPES)
            _check_names("color", [p[1]], TRAIN_COLORS)
        self.split = split
        self.shapes = tuple(shapes)
        self.sizes = tuple(sizes)
        self.heldout = frozenset(pairs)
        self.pairs = self.allowed_pairs()
        if not self.pairs:
            raise ValueError(f"split {split!r} has no (shape, color) combination with shapes {self.shapes}")

    def allowed_pairs(self) -> tuple[tuple[str, str], ...]:
        """All (shape, color) pairs this split may spawn."""
        if self.split in ("train", "id"):
            return tuple((s, c) for s in self.shapes for c in TRAIN_COLORS if (s, c) not in self.heldout)
        if self.split in ("cg", "cg_same_color"):
            return tuple((s, c) for s in self.shapes for c in TRAIN_COLORS if (s, c) in self.heldout)
        return tuple((s, c) for s in self.shapes for c in UNSEEN_COLORS)

    def sample(self, rng: np.random.Generator, num_objects: int) -> list[ObjectSpec]:
        """Draw ``num_objects`` specs. ``cg_same_color`` forces objects 0 and 1 to share a color."""
        if num_objects < 1:
            raise ValueError(f"num_objects must be >= 1, got {num_objects}")
        specs: list[ObjectSpec] = []
        if self.split == "cg_same_color" and num_objects >= 2:
            by_color: dict[str, list[str]] = {}
            for s, c in self.pairs:
                by_color.setdefault(c, []).append(s)
            # a color with two held-out shapes gives two distinct objects; otherwise repeat the shape
            colors = sorted(by_color)
            color = colors[rng.integers(len(colors))]
            shapes = by_color[color]
            for _ in range(2):
                specs.append(ObjectSpec(shapes[rng.integers(len(shapes))], self.sizes[rng.integers(len(self.sizes))], color))
        while len(specs) < num_objects:
            s, c = self.pairs[rng.integers(len(self.pairs))]
            specs.append(ObjectSpec(s, self.sizes[rng.integers(len(self.sizes))], c))
        return specs

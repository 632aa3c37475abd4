"""The ``clevr3d`` scene generator: CLEVR-like objects seen from random cameras on the upper hemisphere.

Per scene: K objects (default 3) with independently uniform shape (cube, cylinder, sphere), size (small,
large), training color (9) and material (matte, glossy), non-overlapping random xy and yaw on a grey floor, and
V (default 6) cameras at random azimuth (full circle), elevation and distance, looking at the scene centre.

``object_factors`` columns are ``CLEVR_FACTOR_NAMES`` = (shape, size, color, material), with the global ids of
:mod:`blockrl.envs.attributes` (so a sphere is shape 3). Segmentation: 0 background, 2+i object i (1 unused).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from blockrl.data.clevr_scene import CLEVR_HALF_EXTENT, ClevrScene, sample_sphere_cameras
from blockrl.envs import attributes as A


class Clevr3DGenerator:
    """Builds one :class:`ClevrScene` and samples scenes from a per-scene random generator."""

    name = "clevr3d"
    factor_names = A.CLEVR_FACTOR_NAMES

    def __init__(
        self,
        name: str = "clevr3d",
        num_train: int = 32,
        num_test: int = 8,
        height: int = 64,
        width: int = 64,
        num_views: int = 6,
        num_objects: int = 3,
        colors: Sequence[str] = A.TRAIN_COLORS,
        heldout_pairs: Sequence[Sequence[str]] = (),
        half_extent: dict | None = None,
        area: Sequence[float] = (0.35, 0.35),
        azimuth: Sequence[float] = (-180.0, 180.0),
        elevation: Sequence[float] = (30.0, 65.0),
        radius: Sequence[float] = (0.9, 1.1),
        fovy: float = 45.0,
    ) -> None:
        if name != self.name:
            raise ValueError(f"Clevr3DGenerator got name={name!r}; expected {self.name!r}")
        A._check_names("color", colors, A.COLOR_NAMES)
        self.num_train, self.num_test = int(num_train), int(num_test)
        self.height, self.width = int(height), int(width)
        self.num_views, self.num_objects = int(num_views), int(num_objects)
        self.colors = tuple(colors)
        self.heldout = {tuple(p) for p in heldout_pairs}
        self.half_extent = dict(CLEVR_HALF_EXTENT if half_extent is None else half_extent)
        if set(self.half_extent) != set(A.SIZES):
            raise ValueError(f"half_extent needs one entry per size {list(A.SIZES)}, got {list(self.half_extent)}")
        self.pairs = [(s, c) for s in A.CLEVR_SHAPES for c in self.colors if (s, c) not in self.heldout]
        if not self.pairs:
            raise ValueError("clevr3d: every (shape, color) pair is held out")
        self.area = tuple(float(a) for a in area)
        self.cam_kwargs = dict(azimuth=tuple(azimuth), elevation=tuple(elevation), radius=tuple(radius), fovy=fovy)
        self._scene: ClevrScene | None = None

    @property
    def scene(self) -> ClevrScene:
        if self._scene is None:  # built lazily: the main process of a multi-worker run never renders
            self._scene = ClevrScene(self.num_objects, self.num_views, self.height, self.width, self.half_extent)
        return self._scene

    def counts(self) -> dict[str, int]:
        return {"train": self.num_train, "test": self.num_test}

    def keys(self) -> dict[str, tuple[tuple[int, ...], torch.dtype]]:
        V, H, W, K = self.num_views, self.height, self.width, self.num_objects
        return {
            "pixels": ((V, H, W, 3), torch.uint8),
            "segmentation": ((V, H, W), torch.uint8),
            "cam_extrinsics": ((V, 4, 4), torch.float32),
            "cam_intrinsics": ((V, 3, 3), torch.float32),
            "object_factors": ((K, len(self.factor_names)), torch.int64),
            "object_pos": ((K, 3), torch.float32),
        }

    def vocabulary(self) -> dict:
        return {
            "factor_names": list(self.factor_names),
            "shapes": list(A.SHAPES), "sizes": list(A.SIZES), "colors": list(A.COLOR_NAMES),
            "materials": list(A.MATERIALS),
            "used": {"shapes": list(A.CLEVR_SHAPES), "colors": list(self.colors)},
            "segmentation": {"0": "background", "1": "agent (unused in clevr3d)", "2+i": "object i"},
            "half_extent": self.half_extent,
        }

    def sample_specs(self, rng: np.random.Generator) -> list[A.ObjectSpec]:
        specs = []
        for _ in range(self.num_objects):
            shape, color = self.pairs[rng.integers(len(self.pairs))]
            size = A.SIZES[rng.integers(len(A.SIZES))]
            material = A.MATERIALS[rng.integers(len(A.MATERIALS))]
            specs.append(A.ObjectSpec(shape, size, color, material))
        return specs

    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """One scene as a dict of numpy arrays with the shapes of :meth:`keys`."""
        from blockrl.data.sampling import sample_positions

        specs = self.sample_specs(rng)
        radii = [self.half_extent[s.size] * np.sqrt(2.0) for s in specs]
        ax, ay = self.area
        xy = sample_positions(rng, radii, (-ax, -ay), (ax, ay))
        yaw = rng.uniform(0.0, np.pi / 2, size=self.num_objects)
        cams = sample_sphere_cameras(rng, self.num_views, **self.cam_kwargs)
        scene = self.scene
        scene.set_objects(specs)
        centres = scene.set_object_poses(xy, yaw)
        scene.set_cameras(cams)
        rgb, seg = scene.render()
        ext, K = scene.camera_matrices()
        return {
            "pixels": rgb,
            "segmentation": seg,
            "cam_extrinsics": ext,
            "cam_intrinsics": K,
            "object_factors": np.array([s.factors(with_material=True) for s in specs], dtype=np.int64),
            "object_pos": centres.astype(np.float32),
        }

    def close(self) -> None:
        if self._scene is not None:
            self._scene.close()
            self._scene = None

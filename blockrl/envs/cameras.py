"""Camera convention shared by every blockrl module.

- ``cam_extrinsics`` is camera-to-world ``[4,4]`` in the **OpenCV** convention: camera x right, y down, z forward
  (the viewing direction). World frame: z up, metres; the table centre lies on the world x-y origin.
- ``cam_intrinsics`` is the pinhole ``K = [[f, 0, W/2], [0, f, H/2], [0, 0, 1]]`` in pixels, with
  ``f = (H/2) / tan(fovy/2)``. Pixel (row i, col j) covers ``u in [j, j+1)``, ``v in [i, i+1)``: its centre is
  ``(j + 0.5, i + 0.5)``. Images are stored top row first (as dm_control renders them).
- MuJoCo cameras look down their -z axis with y up (OpenGL); :func:`mujoco_xyaxes` converts.
- Hemisphere cameras: azimuth 0 looks from +x (the side facing the robot) towards the target, azimuth +90 from +y;
  elevation is above the table plane.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraPose:
    """A camera as blockrl stores it: OpenCV camera-to-world pose and vertical field of view (degrees)."""

    name: str
    extrinsics: np.ndarray  # [4,4] float, OpenCV camera-to-world
    fovy: float = 45.0

    @property
    def position(self) -> np.ndarray:
        return self.extrinsics[:3, 3]


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera-to-world matrix for a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    forward = target - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError("camera eye and target coincide")
    z = forward / norm
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # points down in the image
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def spherical_eye(target, azimuth_deg: float, elevation_deg: float, radius: float) -> np.ndarray:
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    offset = radius * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return np.asarray(target, dtype=np.float64) + offset


def intrinsics(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """Pinhole ``K`` for a MuJoCo camera of vertical field of view ``fovy_deg`` rendered at ``height x width``."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def mujoco_xyaxes(extrinsics: np.ndarray) -> np.ndarray:
    """The 6 numbers of an MJCF ``<camera xyaxes=...>`` for an OpenCV camera-to-world pose."""
    x = extrinsics[:3, 0]
    y_up = -extrinsics[:3, 1]
    return np.concatenate([x, y_up])


def project(points_world: np.ndarray, extrinsics: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project ``[P,3]`` world points; returns pixel coordinates ``[P,2]`` as (u, v) and depth ``[P]``."""
    world_to_cam = np.linalg.inv(extrinsics)
    pts = np.asarray(points_world, dtype=np.float64)
    cam = pts @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    depth = cam[:, 2]
    uv = (cam[:, :2] / depth[:, None]) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
    return uv, depth


@dataclass(frozen=True)
class HemisphereSampler:
    """Random cameras on the front hemisphere, looking at ``target`` (azimuth -90..90 degrees by default)."""

    target: tuple[float, float, float] = (-0.1, 0.0, 0.02)
    azimuth: tuple[float, float] = (-90.0, 90.0)
    elevation: tuple[float, float] = (35.0, 65.0)
    radius: tuple[float, float] = (0.6, 0.8)
    fovy: float = 45.0

    def __post_init__(self) -> None:
        for name in ("azimuth", "elevation", "radius"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"HemisphereSampler.{name}: low {lo} > high {hi}")
        if not -90.0 <= self.azimuth[0] <= self.azimuth[1] <= 90.0:
            raise ValueError(f"azimuth range {self.azimuth} must lie in [-90, 90] (the front hemisphere)")
        if not 0.0 < self.elevation[0] <= self.elevation[1] < 90.0:
            raise ValueError(f"elevation range {self.elevation} must lie in (0, 90) degrees")

    @classmethod
    def from_config(cls, cfg: dict | None) -> "HemisphereSampler":
        """From a config mapping (``env.camera_sampler``; lists become the tuples the dataclass holds)."""
        return cls(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in (cfg or {}).items()})

    def sample(self, rng: np.random.Generator, n: int, prefix: str = "random") -> list[CameraPose]:
        poses = []
        for i in range(n):
            az = rng.uniform(*self.azimuth)
            el = rng.uniform(*self.elevation)
            r = rng.uniform(*self.radius)
            eye = spherical_eye(self.target, az, el, r)
            poses.append(CameraPose(f"{prefix}{i}", look_at(eye, self.target), self.fovy))
        return poses


# The fixed RL cameras (front, left, right of the robot, all looking at the table). "left" is on the robot's
# left (+y), "right" on its right (-y); azimuth/elevation as in HemisphereSampler.
TABLE_TARGET = (0.0, 0.0, 0.0)
# The closest framing (at 45 degrees fovy) in which each view holds the whole spawn region (x +-0.15, y +-0.2, up
# to 6 cm high, 3 px inside the frame) and the arm's shoulder: objects cover 1.8% of a view and a median of 22
# pixels at 64x64 (the earlier 1 m framing: 1.0% and 13 px, with spawn corners outside the side views), and the
# robot is in every view (before: 46-75% of them).
FIXED_CAMERA_SPECS: dict[str, tuple[float, float, float]] = {  # name -> (azimuth, elevation, radius)
    "front": (0.0, 40.0, 0.8),
    "left": (55.0, 40.0, 0.75),
    "right": (-55.0, 40.0, 0.75),
}
FIXED_CAMERA_TARGETS: dict[str, tuple[float, float, float]] = {
    "front": (-0.14, 0.0, 0.03),
    "left": (-0.06, 0.0, 0.03),
    "right": (-0.06, 0.0, 0.03),
}


def fixed_camera(name: str, fovy: float = 45.0) -> CameraPose:
    """One of the named fixed cameras (``FIXED_CAMERA_SPECS``)."""
    if name not in FIXED_CAMERA_SPECS:
        raise ValueError(f"unknown camera {name!r}; allowed values are {list(FIXED_CAMERA_SPECS)} or 'random:N'")
    az, el, r = FIXED_CAMERA_SPECS[name]
    target = FIXED_CAMERA_TARGETS[name]
    return CameraPose(name, look_at(spherical_eye(target, az, el, r), target), fovy)


#: the dataset config keys that say which views an encoder was pretrained on (``views.cameras`` of a checkpoint)
TRAINED_VIEW_KEYS = ("camera_target", "azimuth", "elevation", "radius", "fovy", "fixed_views")


def spherical_coords(eye, target) -> tuple[float, float, float]:
    """``(azimuth, elevation, radius)`` of ``eye`` around ``target`` (degrees, metres), as :func:`spherical_eye`."""
    d = np.asarray(eye, dtype=np.float64) - np.asarray(target, dtype=np.float64)
    r = float(np.linalg.norm(d))
    return float(np.degrees(np.arctan2(d[1], d[0]))), float(np.degrees(np.arcsin(d[2] / r))), r


def _inside(value: float, interval, tol: float) -> bool:
    return float(interval[0]) - tol <= value <= float(interval[1]) + tol


def views_outside(names, sampler: "HemisphereSampler | None", trained: dict, camera_set: str = "random") -> list[str]:
    """The env cameras an encoder never saw in pretraining, each with why (empty: every view is a trained one).

    ``names``: the env's fixed cameras; ``sampler``: its hemisphere sampler when it draws ``random:N`` cameras;
    ``trained``: the dataset's :data:`TRAINED_VIEW_KEYS`; ``camera_set``: which of the dataset's views the encoder
    trained on (``random``: the hemisphere, ``fixed``: the stored front/left/right views). A fixed camera is a
    trained view when the encoder trained on it, or when it lies inside the hemisphere's ranges around its
    target (1 degree, 1 cm of slack) at the same field of view."""
    fovy = float(trained.get("fovy", 45.0))
    out = []
    for name in names:
        pose = fixed_camera(name)
        if camera_set == "fixed":
            if name not in (trained.get("fixed_views") or ()):
                out.append(f"{name} (the encoder trained on the fixed views {list(trained.get('fixed_views') or [])})")
            continue
        az, el, r = spherical_coords(pose.position, trained["camera_target"])
        if not (_inside(az, trained["azimuth"], 1.0) and _inside(el, trained["elevation"], 1.0)
                and _inside(r, trained["radius"], 0.01) and abs(pose.fovy - fovy) < 1e-6):
            out.append(f"{name} (azimuth {az:.0f}, elevation {el:.0f}, radius {r:.2f}, fovy {pose.fovy:g})")
    if sampler is not None:
        ranges = {k: getattr(sampler, k) for k in ("azimuth", "elevation", "radius")}
        same_target = np.allclose(sampler.target, trained["camera_target"], atol=0.01)
        if camera_set == "fixed" or not same_target or abs(sampler.fovy - fovy) > 1e-6 or not all(
                _inside(lo, trained[k], 1e-6) and _inside(hi, trained[k], 1e-6) for k, (lo, hi) in ranges.items()):
            out.append(f"random ({', '.join(f'{k} {list(v)}' for k, v in ranges.items())}, target "
                       f"{list(sampler.target)}, fovy {sampler.fovy:g})")
    return out

"""Process-wide set-up that must happen before MuJoCo or a GL context exists.

Two traps (shared/NOTES.md): ``MUJOCO_GL`` must be set before ``mujoco``/``dm_control`` is imported, and a Mesa GL
context created before ``triton`` is imported segfaults. ``blockrl/__init__`` calls :func:`configure` first thing,
so any ``import blockrl...`` (scripts, tests, ParallelEnv workers) is safe.
"""
from __future__ import annotations

import os

DEFAULT_GL = "egl"
_ALLOWED_GL = ("egl", "osmesa", "glfw")


def configure() -> str:
    """Default ``MUJOCO_GL`` to EGL (unless the user chose) and import triton-using packages before any GL."""
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_GL)
    if backend not in _ALLOWED_GL:
        raise ValueError(f"MUJOCO_GL={backend!r} is not supported; use one of {_ALLOWED_GL}")
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    # tensordict imports torch and triton; doing it here, before mujoco/dm_control, avoids the Mesa segfault.
    import tensordict  # noqa: F401
    return backend

"""Process-wide set-up that must happen before MuJoCo or a GL context exists.

Two traps: ``MUJOCO_GL`` must be set before ``mujoco``/``dm_control`` is imported, and a Mesa GL context created
before ``triton`` is imported segfaults. ``blockrl/__init__`` calls :func:`configure` first thing, so any
``import blockrl...`` (scripts, tests, ParallelEnv workers) is safe.

:func:`configure` only sets environment variables and installs an import hook; it imports nothing heavy, so
``import blockrl`` and ``blockrl-<tool> --help`` stay fast. The hook imports ``tensordict`` (which imports torch
and triton) at the moment ``mujoco`` or ``dm_control`` is first imported, before either can create a GL context.
"""
from __future__ import annotations

import importlib.abc
import os
import sys

DEFAULT_GL = "egl"
_ALLOWED_GL = ("egl", "osmesa", "glfw")
GL_PACKAGES = ("mujoco", "dm_control")  # importing either may create a GL context
TRITON_FIRST = "tensordict"  # imports torch and triton


class TritonBeforeGL(importlib.abc.MetaPathFinder):
    """Imports :data:`TRITON_FIRST` just before the first import of a :data:`GL_PACKAGES` package; finds nothing
    itself (returns ``None``, so the normal finders load the package)."""

    def __init__(self) -> None:
        self.done = False

    def find_spec(self, fullname, path=None, target=None):
        if not self.done and fullname.partition(".")[0] in GL_PACKAGES:
            self.done = True  # set first: the import below may itself import mujoco
            import_triton_first()
        return None


def import_triton_first() -> None:
    """Import torch/triton (through tensordict) now; call it before creating a GL context by other means."""
    __import__(TRITON_FIRST)


def configure() -> str:
    """Default ``MUJOCO_GL`` to EGL (unless the user chose) and make triton load before any GL package."""
    backend = os.environ.setdefault("MUJOCO_GL", DEFAULT_GL)
    if backend not in _ALLOWED_GL:
        raise ValueError(f"MUJOCO_GL={backend!r} is not supported; use one of {_ALLOWED_GL}")
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    if any(name in sys.modules for name in GL_PACKAGES):
        import_triton_first()  # too late to come first, but the earliest we can
    elif not any(isinstance(f, TritonBeforeGL) for f in sys.meta_path):
        sys.meta_path.insert(0, TritonBeforeGL())
    return backend

"""Encoder configs and checkpoints for any encoder class, blockrl's or a user's.

An encoder config (``conf/encoder/*.yaml`` or a user's own, found through ``hydra.searchpath``) is a Hydra node
whose ``_target_`` builds the module; three keys belong to blockrl and never reach the constructor:
``name`` (a label), ``checkpoint`` (load a pretrained encoder instead) and ``layout`` (an analysed
:class:`SlotLayout` to adopt, see :func:`blockrl.encoders.build_encoder`).

A checkpoint is the dict ``{config, model, layout, step, [analysis], ...}``: ``config`` is the constructor config
*with* its ``_target_`` (the :func:`encoder_spec`), so :func:`load_encoder` rebuilds the same class, a user's
included; ``model`` its ``state_dict``; ``layout`` its ``SlotLayout.to_dict()``. Checkpoints written before
``_target_`` was stored (their config is bare SceneModel arguments) load as :class:`SceneModel`.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch

from blockrl.encoders.layout import SlotLayout
from blockrl.utils.io import load_checkpoint

BLOCKRL_KEYS = ("name", "checkpoint", "layout")  # encoder-config keys read by blockrl, not by the constructor
SCENE_MODEL_TARGET = "blockrl.encoders.SceneModel"
CHECKPOINT_KEYS = ("config", "model", "layout")


def plain(obj: Any) -> Any:
    """A DictConfig/ListConfig (resolved) or nested mapping/sequence as plain dicts and lists."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(obj, (DictConfig, ListConfig)):
        return OmegaConf.to_container(obj, resolve=True)
    if isinstance(obj, Mapping):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    return obj


def encoder_spec(enc_cfg: Mapping) -> dict:
    """The constructor config of an encoder config: plain, resolved, ``_target_`` kept, blockrl's keys dropped."""
    spec = {k: v for k, v in plain(enc_cfg).items() if k not in BLOCKRL_KEYS}
    if "_target_" not in spec:
        raise ValueError(f"an encoder config needs _target_ (the class or factory that builds it); got keys "
                         f"{sorted(spec)}")
    return spec


def instantiate_encoder(spec: Mapping) -> torch.nn.Module:
    """``hydra.utils.instantiate`` of a spec, arguments converted to plain containers (unless it says otherwise).

    A constructor's own ValueError/TypeError surfaces as itself, not wrapped in Hydra's InstantiationException
    (which still reports a target that cannot be imported)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    try:
        return instantiate({"_convert_": "all", **encoder_spec(spec)})
    except InstantiationException as e:
        if isinstance(e.__cause__, (ValueError, TypeError, KeyError)):
            raise e.__cause__
        raise


def encoder_state(model: torch.nn.Module, spec: Mapping, step: int = 0, **extra) -> dict:
    """The checkpoint dict of ``model`` built from ``spec`` (``extra``: optimiser state, analysis, ...)."""
    return {"config": encoder_spec(spec), "model": model.state_dict(), "layout": model.layout.to_dict(),
            "step": int(step), **extra}


def stored_spec(config: Mapping) -> dict:
    """A checkpoint's config as a spec: old checkpoints without ``_target_`` are SceneModel arguments."""
    config = dict(config)
    return config if "_target_" in config else {"_target_": SCENE_MODEL_TARGET, **config}


def apply_layout(model: torch.nn.Module, layout: SlotLayout, source: str) -> None:
    """Make ``model.layout`` the given layout (same slot count and size); ``source`` names it in errors."""
    mine = model.layout
    if (layout.num_slots, layout.slot_dim) != (mine.num_slots, mine.slot_dim):
        raise ValueError(f"{source} has {layout.num_slots} slots of size {layout.slot_dim}, but the encoder "
                         f"({type(model).__name__}) has {mine.num_slots} slots of size {mine.slot_dim}: it "
                         f"describes another encoder")
    if layout == mine:
        return
    if not hasattr(model, "set_layout"):
        raise TypeError(f"{type(model).__name__} has no set_layout(layout), so it cannot adopt the layout of "
                        f"{source} ({layout.to_dict()} instead of its own {mine.to_dict()})")
    try:
        model.set_layout(layout)
    except ValueError as e:
        raise ValueError(f"{source} does not fit the encoder: {e}") from e


def load_encoder(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> torch.nn.Module:
    """Rebuild the encoder of a checkpoint: instantiate its stored ``_target_``, load the weights, adopt the layout.

    The module gets ``checkpoint_step``, ``analysis`` (``None`` unless the checkpoint holds one),
    ``encoder_spec`` (the spec it was built from) and ``trained_views`` (``{"image_size": [H, W]}`` of the views it
    was pretrained on; ``None`` for checkpoints that did not record it). A file that is not an encoder checkpoint, or whose weights do
    not fit its config, raises ``ValueError``.
    """
    state = load_checkpoint(path, map_location=map_location)
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise ValueError(f"checkpoint {path} is not an encoder checkpoint: it lacks {missing} (has {sorted(state)})")
    spec = stored_spec(state["config"])
    from hydra.errors import InstantiationException

    try:
        model = instantiate_encoder(spec)
        model.load_state_dict(state["model"])
        apply_layout(model, SlotLayout.from_dict(state["layout"]), f"the layout stored in {path}")
    except InstantiationException as e:
        raise ValueError(f"checkpoint {path}: its encoder {spec['_target_']} could not be built (is the package "
                         f"that defines it importable, e.g. on PYTHONPATH?): {e}") from e
    except (RuntimeError, ValueError, TypeError) as e:
        raise ValueError(f"checkpoint {path} does not match its encoder config ({spec['_target_']}): {e}") from e
    model.checkpoint_step = int(state.get("step", 0))
    model.analysis = state.get("analysis")
    model.encoder_spec = spec
    model.trained_views = state.get("views")
    return model.to(map_location)

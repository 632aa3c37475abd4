"""Dataset recipes: the pretraining settings a dataset needs at a scale, applied from config, not typed by users.

``scale.pretrain.dataset_recipes`` maps a dataset's name (its manifest's ``dataset``: ``franka3d``, ``clevr3d``) to
nested config values, e.g. at ``scale=cpu``: franka3d's objects cover 2% of a view, so a quarter of the target
rays come from object pixels and the mask losses weigh 0.1 (docs/object-discovery.md). ``blockrl-pretrain`` merges
the recipe of its ``data`` into the run's config before building anything; a key given on the command line wins
over the recipe, and the values applied are logged in the run's config (``dataset_recipe_applied``).
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from blockrl.utils.errors import ConfigError


def dataset_name(data) -> str | None:
    """The generator name in ``data/manifest.json`` (``None`` for ``data=synthetic`` or a folder without one)."""
    manifest = Path(str(data)) / "manifest.json"
    if str(data) == "synthetic" or not manifest.is_file():
        return None
    return json.loads(manifest.read_text()).get("dataset")


def _leaves(tree, prefix: str = "") -> dict:
    out = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        out.update(_leaves(value, path + ".") if isinstance(value, dict) else {path: value})
    return out


def command_line_keys() -> set[str]:
    """Config keys set by this process's Hydra overrides (empty outside a Hydra app: tests, library calls)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return set()
    keys = set()
    for override in HydraConfig.get().overrides.task:
        key = override.split("=", 1)[0].lstrip("+~")
        keys.add(key)
    return keys


def apply_dataset_recipe(cfg: DictConfig, explicit: set[str] | None = None) -> dict:
    """Merge the recipe of ``cfg.data``'s dataset into ``cfg`` in place, except keys in ``explicit`` (default: the
    command line's); returns the ``{dotted key: value}`` applied. Unknown recipe keys are a config error."""
    recipes = cfg.get("dataset_recipes")
    recipes = OmegaConf.to_container(recipes, resolve=True) if recipes is not None else {}
    name = dataset_name(cfg.data)
    if not name or name not in recipes:
        return {}
    explicit = command_line_keys() if explicit is None else explicit
    applied = {}
    for key, value in _leaves(recipes[name]).items():
        if key in explicit or any(key.startswith(k + ".") for k in explicit):
            continue
        if OmegaConf.select(cfg, key, default="__missing__") == "__missing__" and not key.startswith("loader."):
            raise ConfigError(f"dataset_recipes.{name}: {key} is not a key of this config")
        with open_dict(cfg):
            OmegaConf.update(cfg, key, value, merge=True, force_add=key.startswith("loader."))
        applied[key] = value
    with open_dict(cfg):
        cfg.dataset_recipe_applied = {"dataset": name, "values": applied}
    logging.getLogger(__name__).info("dataset recipe of %s applied: %s", name, applied)
    return applied

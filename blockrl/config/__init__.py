"""Config validation: every value a user can type is checked before a tool does any work.

``validate(cfg, "train")`` checks a composed config against the tool's tables in :mod:`blockrl.config.schema`
and raises :class:`ConfigError` with one line naming the key, the value given and what is allowed::

    rl.batch_size=-3: must be an integer > 0
    rl.batch_size=-3 (from scale.rl.batch_size): must be an integer > 0

Unknown keys on the command line are refused earlier, by Hydra's struct mode. Importing this package costs no
torch import, so ``blockrl.utils.cli`` validates before the tool's heavy modules load.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from blockrl.config import schema
from blockrl.config.rules import show
from blockrl.utils.errors import ConfigError

__all__ = ["ConfigError", "validate", "TOOLS"]

TOOLS = tuple(schema.TOOLS)
CONF = Path(__file__).resolve().parents[1] / "conf"
_ABSENT = object()
_SINGLE_INTERPOLATION = re.compile(r"\$\{([\w.]+)\}")


def validate(cfg: Any, tool: str) -> None:
    """Raise :class:`ConfigError` (one line) for the first value of ``cfg`` that ``tool`` does not accept.

    ``cfg`` is a composed DictConfig (with or without its ``hydra`` node) or a plain dict.
    """
    from omegaconf import DictConfig, OmegaConf

    if tool not in schema.TOOLS:
        raise ValueError(f"unknown tool {tool!r}; known tools are {list(schema.TOOLS)}")
    if not isinstance(cfg, DictConfig):
        cfg = OmegaConf.create(cfg)
    values: dict[str, Any] = {}
    for table in schema.TOOLS[tool]:
        for key, rule in table.items():
            value = _value(cfg, key)
            if value is _ABSENT:
                continue
            values[key] = value
            msg = rule.check(value)
            if msg is not None:
                raise ConfigError(f"{_given(cfg, key, value)}: {msg}")
    for check in _CROSS_CHECKS.get(tool, ()):
        check(values)


def _value(cfg, key: str) -> Any:
    """The resolved value at ``key`` (plain Python), ``_ABSENT`` when the config has no such key."""
    from omegaconf import DictConfig, ListConfig, OmegaConf
    from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

    try:
        value = OmegaConf.select(cfg, key, default=_ABSENT, throw_on_missing=True)
        if isinstance(value, (DictConfig, ListConfig)):
            value = OmegaConf.to_container(value, resolve=True, throw_on_missing=True)
    except MissingMandatoryValue:
        need = schema.REQUIRED_TEXT.get(key, "a value")
        raise ConfigError(f"{key} is required: give {key}=..., {need}") from None
    except OmegaConfBaseException as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ConfigError(f"{key}: {first}") from None
    return value


def _given(cfg, key: str, value: Any) -> str:
    """``key=value``, plus ``(from other.key)`` when the value came through an interpolation of another key."""
    from omegaconf import OmegaConf

    text = f"{key}={show(value)}"
    try:
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        raw = OmegaConf.to_container(node, resolve=False).get(leaf) if node is not None else None
    except Exception:  # noqa: BLE001 - the source is a courtesy; the message stands without it
        raw = None
    m = _SINGLE_INTERPOLATION.fullmatch(raw) if isinstance(raw, str) else None
    if m and m.group(1) != key:
        text += f" (from {m.group(1)})"
    return text


# ------------------------------------------------------------------------------------- checks across keys
def _at_most(values: dict, key: str, bound_key: str, default: int | None = None) -> None:
    v, bound = values.get(key), values.get(bound_key, default)
    if isinstance(v, int) and isinstance(bound, int) and v > bound:
        raise ConfigError(f"{key}={v}: must be <= {bound_key} ({bound})")


def _per_object_entry(values: dict, key: str) -> None:
    v, k = values.get(key), values.get("env.num_objects")
    if isinstance(v, list) and isinstance(k, int) and len(v) < k:
        raise ConfigError(f"{key}={show(v)}: has no entry for env.num_objects={k} (give one value per object count "
                          f"1..{k}, or one number)")


def _check_train(values: dict) -> None:
    for key in ("env.moving_objects", "rl.reward_objects", "rl.her_relabel_objects", "encoder.visible_objects",
                "policy.actor_objects", "policy.critic_objects"):
        _at_most(values, key, "env.num_objects")
    for key in ("frames", "rl.buffer_size"):
        _per_object_entry(values, key)
    _heads_divide(values)
    _check_curriculum(values)
    if str(values.get("policy._target_", "")).endswith("EITPolicy") and \
            values.get("policy.critic", "eit") not in schema.EIT_CRITICS:
        raise ConfigError(f"policy.critic={show(values['policy.critic'])}: policy=eit takes one of "
                          f"{', '.join(schema.EIT_CRITICS)}")
    if values.get("rl.shuffle_tags") and values.get("encoder.identity") != "index":
        raise ConfigError("rl.shuffle_tags=true: needs encoder=state with encoder.identity=index "
                          f"(encoder.identity={show(values.get('encoder.identity'))})")


def _check_curriculum(values: dict) -> None:
    stages, k = values.get("rl.curriculum.moving_objects"), values.get("env.num_objects")
    if stages is None or not isinstance(k, int):
        return
    from blockrl.rl.curriculum import check_stages  # torch-free

    check_stages(stages, k, values.get("env.moving_objects"))


def _heads_divide(values: dict) -> None:
    dim, heads = values.get("policy.embed_dim"), values.get("policy.num_heads")
    if isinstance(dim, int) and isinstance(heads, int) and dim % heads:
        raise ConfigError(f"policy.num_heads={heads}: must divide policy.embed_dim ({dim})")


def _check_render(values: dict) -> None:
    _at_most(values, "env.moving_objects", "env.num_objects")


def _check_analyze(values: dict) -> None:
    view, n = values.get("single_view"), values.get("num_input_views")
    if isinstance(view, int) and isinstance(n, int) and view >= n:
        raise ConfigError(f"single_view={view}: must be one of the multi-view inputs 0..{n - 1} (num_input_views={n})")


def _check_eval(values: dict) -> None:
    settings = values.get("env_settings") or {}
    for name, split in settings.items():
        if split not in schema.SPLITS:
            raise ConfigError(f"env_settings.{name}={show(split)}: must be one of {', '.join(schema.SPLITS)}")
    bad = [s for s in values.get("settings") or [] if s not in settings]
    if bad:
        raise ConfigError(f"settings={show(values['settings'])}: each must be one of {', '.join(settings)} "
                          f"(the keys of env_settings)")


_CROSS_CHECKS = {"train": (_check_train,), "render": (_check_render,), "analyze": (_check_analyze,),
                 "eval": (_check_eval,)}

"""The RL env: batched ``FrankaPushEnv`` (any Hydra ``_target_`` env) with a step limit and the frozen encoder."""
from __future__ import annotations

import functools

from torchrl.envs import ParallelEnv, SerialEnv, StepCounter, TransformedEnv

from blockrl.encoders.transform import EncoderTransform, encoder_kind
from blockrl.envs.task import SUCCESS_RADIUS, horizon_for
from blockrl.utils.errors import ConfigError

def per_objects(value, num_objects: int, name: str):
    """Config values may be one number or a list indexed by object count (ECRL's per-K settings)."""
    if isinstance(value, (list, tuple)) or (hasattr(value, "__len__") and not isinstance(value, str)):
        value = list(value)
        if not 1 <= num_objects <= len(value):
            raise ConfigError(f"{name}={value} has no entry for {num_objects} objects")
        return value[num_objects - 1]
    return value


def env_horizon(env_cfg: dict) -> int:
    """The episode length the env config sets (``env.horizon``; null: ECRL's 30/50/100 steps for 1/2/3 objects)."""
    return horizon_for(int(env_cfg.get("num_objects", 1)), env_cfg.get("horizon"))


def env_success_radius(env_cfg: dict) -> float:
    """``env.success_radius`` (metres, xy), the one radius training, HER and evaluation use."""
    return float(env_cfg.get("success_radius", SUCCESS_RADIUS))


def _make_one_env(env_cfg: dict, horizon: int, seed: int, overrides: dict) -> TransformedEnv:
    from hydra.utils import instantiate

    cfg = {**env_cfg, **overrides, "seed": seed}
    return TransformedEnv(instantiate(cfg), StepCounter(max_steps=horizon))


def make_env(env_cfg: dict, encoder, *, num_envs: int, horizon: int, seed: int, parallel: bool = False,
             views=None, drop_images: bool = True, **env_overrides) -> TransformedEnv:
    """``TransformedEnv(SerialEnv|ParallelEnv(n, env + StepCounter), EncoderTransform)``.

    The encoder runs once on the batch in the main process (so it is never pickled); ``env_overrides`` (split,
    cameras, render, ...) go to every sub-env. State encoders get ``render=False`` unless told otherwise.
    """
    env_cfg = dict(env_cfg)
    if encoder_kind(encoder) == "state":
        env_overrides.setdefault("render", False)
    elif drop_images:  # segmentation is an extra render pass per step that nothing downstream reads
        env_overrides.setdefault("segmentation", False)
    fns = [functools.partial(_make_one_env, env_cfg, horizon, seed + i, env_overrides) for i in range(num_envs)]
    batched = (ParallelEnv if parallel and num_envs > 1 else SerialEnv)(num_envs, fns)
    drop = ("pixels", "goal_pixels", "segmentation") if drop_images else ()
    env = TransformedEnv(batched, EncoderTransform(encoder, views=views, drop_keys=drop))
    env.set_seed(seed)
    return env

"""The frozen encoder as a TorchRL ``Transform``: env observations -> ``slots`` and ``goal_slots``.

Why a ``Transform`` subclass and not ``ModuleTransform``: the latter does not run at reset, and the goal must be
encoded exactly there, once per episode. Goal slots are then carried from the root tensordict to ``next`` at
every step (stateless, so batched envs, partial resets and collectors just work).

Any module with a ``.layout`` (:class:`~blockrl.encoders.layout.SlotLayout`) is accepted, of one of two kinds:

- image (``encode(pixels [B,V,H,W,3], cam_extrinsics [B,V,4,4], cam_intrinsics [B,V,3,3]) -> [B,N,D]``, e.g.
  a pretrained :class:`SceneModel` or a user's encoder): current slots from ``pixels``, goal slots from
  ``goal_pixels`` (the same cameras on the goal scene). ``views`` picks the input views (``None``: all the env
  renders; ``[i]``: a single view; random unseen cameras are the env's job, ``cameras="random:N"``);
- state (``encode_state(object_pos, object_factors, ee_pos)`` / ``encode_goal(desired_goal, object_factors,
  object_pos, goal_ee_pos)``, e.g. the oracle :class:`StateEncoder`): slots from ground-truth positions and
  factors, goal slots from ``desired_goal``.

Images (``pixels``, ``goal_pixels``, ``segmentation``) are removed from the output (``drop_keys``) so that
nothing downstream (replay above all) stores them; eval keeps them for videos with ``drop_keys=()``.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

IMAGE_KEYS = ("pixels", "goal_pixels", "segmentation")
STATE_KEYS = ("object_pos", "object_factors", "ee_pos", "desired_goal")
CAMERA_KEYS = ("cam_extrinsics", "cam_intrinsics")


def encoder_kind(encoder) -> str:
    """``"state"`` (has ``encode_state``/``encode_goal``) or ``"image"`` (has ``encode``)."""
    if hasattr(encoder, "encode_state") and hasattr(encoder, "encode_goal"):
        return "state"
    if hasattr(encoder, "encode"):
        return "image"
    raise TypeError(f"{type(encoder).__name__} is not an encoder: it needs encode(pixels, extrinsics, intrinsics) "
                    "or encode_state(...)/encode_goal(...)")


class EncoderTransform(Transform):
    """Writes ``slots`` (every step) and ``goal_slots`` (at reset, then carried) from a frozen encoder.

    Args:
        encoder: any image or state encoder (see the module doc; set to eval mode, gradients off).
        views: view indices fed to an image encoder (``None``: all).
        drop_keys: observation keys removed from the output (default: the images).
        out_keys: names of the slot and goal-slot entries.
    """

    def __init__(self, encoder, views: Sequence[int] | None = None, drop_keys: Sequence[str] = IMAGE_KEYS,
                 out_keys: Sequence[str] = ("slots", "goal_slots")) -> None:
        kind = encoder_kind(encoder)
        in_keys = list(STATE_KEYS) if kind == "state" else ["pixels", "goal_pixels", *CAMERA_KEYS]
        super().__init__(in_keys=in_keys, out_keys=list(out_keys))
        self.kind = kind
        self.encoder = encoder
        if isinstance(encoder, torch.nn.Module):
            encoder.eval()
            encoder.requires_grad_(False)
        self.layout = encoder.layout
        self.views = None if views is None else [int(v) for v in views]
        if self.views is not None and (not self.views or min(self.views) < 0):
            raise ValueError(f"views must be a non-empty list of view indices >= 0 (or null for all), got {views}")
        if kind == "state" and self.views is not None:
            raise ValueError("views only applies to image encoders; encoder=state reads ground truth")
        self.drop_keys = tuple(drop_keys)

    # ------------------------------------------------------------------ encoding
    def _pick(self, x: torch.Tensor, view_dim: int) -> torch.Tensor:
        if self.views is None:
            return x
        n = x.shape[view_dim]
        if max(self.views) >= n:
            raise ValueError(f"views={self.views} but the env renders {n} views")
        return x.index_select(view_dim, torch.tensor(self.views, device=x.device))

    def _encoder_device(self) -> torch.device | None:
        if not isinstance(self.encoder, torch.nn.Module):
            return None
        tensor = next(iter(self.encoder.parameters()), None)
        tensor = next(iter(self.encoder.buffers()), None) if tensor is None else tensor
        return None if tensor is None else tensor.device

    @torch.no_grad()
    def _encode(self, td: TensorDictBase, goal: bool) -> torch.Tensor:
        """The encoding of ``td`` on the encoder's device (``blockrl-train device=cuda``), returned on ``td``'s."""
        device = self._encoder_device()
        keys = [k for k in (*self.in_keys, "goal_ee_pos") if k in td.keys()]
        home = td.get(keys[0]).device if keys else device
        if device is None or home == device:
            return self._encode_here(td, goal)
        return self._encode_here(td.select(*keys).to(device), goal).to(home)

    def _encode_here(self, td: TensorDictBase, goal: bool) -> torch.Tensor:
        lead = td.batch_size
        if self.kind == "state":
            missing = [k for k in STATE_KEYS if k not in td.keys()]
            if missing:
                raise KeyError(f"encoder=state needs env keys {missing}; got {sorted(map(str, td.keys()))}")
            if goal:
                return self.encoder.encode_goal(td["desired_goal"], td["object_factors"], td["object_pos"],
                                                td.get("goal_ee_pos", None))
            return self.encoder.encode_state(td["object_pos"], td["object_factors"], td["ee_pos"])
        key = "goal_pixels" if goal else "pixels"
        missing = [k for k in (key, *CAMERA_KEYS) if k not in td.keys()]
        if missing:
            raise KeyError(f"an image encoder needs env keys {missing} (is the env built with render=True?); "
                           f"got {sorted(map(str, td.keys()))}")
        pix = self._pick(td[key], -4)
        ext = self._pick(td["cam_extrinsics"], -3)
        intr = self._pick(td["cam_intrinsics"], -3)
        flat = lambda x, k: x.reshape(-1, *x.shape[x.ndim - k:])  # noqa: E731
        slots = self.encoder.encode(flat(pix, 4), flat(ext, 3), flat(intr, 3))
        return slots.reshape(*lead, *slots.shape[-2:])

    def _drop(self, td: TensorDictBase) -> TensorDictBase:
        present = [k for k in self.drop_keys if k in td.keys()]
        return td.exclude(*present) if present else td

    # ------------------------------------------------------------------ TorchRL hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        slots_key, goal_key = self.out_keys
        mask = None if tensordict is None else tensordict.get("_reset", None)
        have_prev = tensordict is not None and goal_key in tensordict.keys() and slots_key in tensordict.keys()
        if mask is not None and have_prev and tensordict_reset.batch_size:
            mask = mask.reshape(tensordict_reset.batch_size)
            slots = tensordict.get(slots_key).clone()
            goal = tensordict.get(goal_key).clone()
            if mask.any():
                sub = tensordict_reset[mask]
                slots[mask] = self._encode(sub, goal=False).to(slots.dtype)
                goal[mask] = self._encode(sub, goal=True).to(goal.dtype)
        else:
            slots = self._encode(tensordict_reset, goal=False)
            goal = self._encode(tensordict_reset, goal=True)
        tensordict_reset.set(slots_key, slots)
        tensordict_reset.set(goal_key, goal)
        return self._drop(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        slots_key, goal_key = self.out_keys
        next_tensordict.set(slots_key, self._encode(next_tensordict, goal=False))
        goal = tensordict.get(goal_key, None)
        if goal is None:  # stepping without a reset through this transform: encode the goal now
            goal = self._encode(next_tensordict, goal=True)
        next_tensordict.set(goal_key, goal)
        return self._drop(next_tensordict)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        """Stand-alone use (``transform(td)``, e.g. on stored data): encode both from the given entries."""
        slots_key, goal_key = self.out_keys
        next_tensordict.set(slots_key, self._encode(next_tensordict, goal=False))
        if goal_key not in next_tensordict.keys():
            next_tensordict.set(goal_key, self._encode(next_tensordict, goal=True))
        return self._drop(next_tensordict)

    forward = _call

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        n, d = self.layout.num_slots, self.layout.slot_dim
        shape = (*observation_spec.shape, n, d)
        device = observation_spec.device
        for key in self.out_keys:
            observation_spec[key] = Unbounded(shape=shape, dtype=torch.float32, device=device)
        for key in self.drop_keys:
            if key in observation_spec.keys():
                del observation_spec[key]
        return observation_spec

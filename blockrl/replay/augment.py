"""Replay augmentation: object tags permuted per sample (``rl.shuffle_tags``; not in the paper nor ECRL).

With ``encoder=state identity=index`` object i and goal object i carry the same constant one-hot tag i in their
static (non-position) blocks: the tag says which goal is whose, and nothing else. Which physical object the
simulator calls 1 is arbitrary (attributes are drawn per object, and the tag hides them), so giving the objects
their tags in another order, the same order in the state, the next state and the goal slots, is a symmetry of the
task: the Eq. 11 reward and success, which only pair each object with its own goal, do not change.

Why: a policy trained where one tag never varied has never trained the weights of the others. Measured on the
2-object task warm-started from a 1-object run whose second object was hidden (``encoder.visible_objects=1``), the
EIT actor kept pushing object 1 and its input gradient for object 2 fell to a tenth of object 1's. Permuting the tags in every
replay sample makes each tag play every object's role, so no object's input can stay untrained.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from blockrl.encoders.layout import SlotLayout


def check_shuffle_tags(encoder) -> None:
    """Refuse ``rl.shuffle_tags`` where the static blocks are not arbitrary per-object tags."""
    from blockrl.encoders.state import StateEncoder

    if not isinstance(encoder, StateEncoder) or encoder.identity != "index":
        raise ValueError("rl.shuffle_tags=true permutes the objects' index tags, so it needs encoder=state with "
                         f"encoder.identity=index (got {type(encoder).__name__}, identity="
                         f"{getattr(encoder, 'identity', None)!r}): attribute blocks and image slots belong to "
                         "their object")
    if encoder.visible_objects < encoder.num_objects:
        raise ValueError(f"rl.shuffle_tags=true with encoder.visible_objects={encoder.visible_objects} < "
                         f"num_objects={encoder.num_objects}: a tag moved onto a hidden (zeroed) object would "
                         "un-hide it")


def permute_object_tags(batch: TensorDictBase, layout: SlotLayout, keys: Sequence,
                        generator: torch.Generator | None = None) -> TensorDictBase:
    """A shallow copy of ``batch [B]`` whose object slots in ``keys`` (``[B, N, D]``, those present) swap their
    static blocks by one random permutation per sample, the same for every key; positions stay put."""
    if layout.num_blocks is None or not layout.static_blocks:
        raise ValueError("permute_object_tags needs a block layout with static (non-position) blocks")
    objects = torch.tensor(layout.objects, dtype=torch.long)
    k, b = len(layout.objects), batch.shape[0]
    out = batch.clone(False)
    if k < 2:
        return out
    perm = torch.rand(b, k, generator=generator).argsort(-1)  # perm[s, i]: the object whose tag object i takes
    static = torch.zeros(layout.num_blocks, dtype=torch.bool)
    static[list(layout.static_blocks)] = True
    static = static.repeat_interleave(layout.block_dim)  # [D]
    for key in keys:
        x = out.get(key, None)
        if x is None:
            continue
        obj = x[:, objects.to(x.device)]  # [B, K, D]
        d = obj.shape[-1]
        tagged = obj.gather(1, perm.to(x.device)[..., None].expand(b, k, d))
        x = x.clone()
        x[:, objects.to(x.device)] = torch.where(static.to(x.device), tagged, obj)
        out.set(key, x)
    return out

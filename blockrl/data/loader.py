"""Pretraining batches from a multi-view dataset: input views + target rays with their RGB and segmentation.

A batch is a ``TensorDict`` with batch size ``[B]`` and EXACTLY these keys (encoders code against them):

================== ======================= ===============================================================
key                shape, dtype            meaning
================== ======================= ===============================================================
input_pixels       [B,Vi,H,W,3] float32    input views, RGB in [0, 1]
input_extrinsics   [B,Vi,4,4] float32      their OpenCV camera-to-world poses
input_intrinsics   [B,Vi,3,3] float32      their pinhole K
target_origins     [B,R,3] float32         target ray origins (world), from :func:`blockrl.data.rays.get_rays`
target_dirs        [B,R,3] float32         unit target ray directions
target_rgb         [B,R,3] float32         colour of the pixel each ray passes through, in [0, 1]
target_seg         [B,R] int64             its segmentation id: 0 background, 1 agent, 2+i object i
object_factors     [B,K,F] int64           shape, size, color (, material) ids per object
object_pos         [B,K,3] float32         object centres (world, metres)
scene_index        [B] int64               index of the scene in its part
input_views        [B,Vi] int64            which stored views are the inputs
target_views       [B,T] int64             (full-view mode only) which views the rays cover, in order
================== ======================= ===============================================================

In full-view mode ``R = T*H*W`` and the rays of target view ``t`` are ``[t*H*W:(t+1)*H*W]`` in row-major pixel
order, so ``target_rgb.view(B, T, H, W, 3)`` is the target image (PSNR, FG-ARI, novel-view pictures).

Batches are gathered at once (``__getitems__``): B scenes are read from the memmap with one indexed read and
rays are sampled with vectorised gathers, so loading is far cheaper than a training step.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict
from torch.utils.data import DataLoader, Dataset

from blockrl.data.rays import get_rays, pixel_grid
from blockrl.data.storage import DatasetError, load_dataset
from blockrl.envs.attributes import OBJECT_ID_OFFSET

BATCH_KEYS: tuple[str, ...] = (
    "input_pixels", "input_extrinsics", "input_intrinsics", "target_origins", "target_dirs", "target_rgb",
    "target_seg", "object_factors", "object_pos", "scene_index", "input_views",
)
CAMERA_SETS = ("random", "fixed")


def _identity(batch):
    return batch


class MultiViewDataset(Dataset):
    """Scenes of one dataset part as pretraining examples; index it with a list to get a whole batch.

    Args:
        root, part: the dataset directory and ``train``/``test``.
        num_input_views: an int (that many views per scene), a ``(low, high)`` pair (per batch, a count drawn
            uniformly from ``low..high`` inclusive), or ``"all"``. ``1`` is the single-view setting.
        input_views: fixed view indices to use as inputs (overrides random choice; e.g. ``[0]``).
        target_views: view indices that may supply target rays (``None``: every view).
        targets_include_inputs: whether target rays may come from the input views (OSRT trains both ways).
        num_rays: R rays per scene (ignored in full-view mode).
        full_view: return every pixel of every target view (evaluation, novel-view images).
        fixed_seed: make view and ray choices a deterministic function of the batch's scene indices (eval);
            ``None`` uses torch's global RNG (which DataLoader seeds per worker).
        camera_set: ``random`` (hemisphere views) or ``fixed`` (the franka3d ``fixed_*`` front/left/right views).
        object_ray_fraction: share of the R rays drawn uniformly from object pixels (segmentation id >= 2) of the
            target views instead of from all pixels; scenes without a visible object draw them uniformly. Not in
            the paper, 0 by default: small objects cover about 1% of a franka3d view at 64x64, so uniform rays
            give them almost no reconstruction gradient.
        verify: check every chunk's checksum when the dataset is first opened (in this process; DataLoader
            workers, which reopen it, check only the file sizes). A damaged dataset raises
            :class:`blockrl.data.DatasetError` instead of training on it.
    """

    def __init__(
        self,
        root,
        part: str = "train",
        num_input_views: int | Sequence[int] | str = 3,
        input_views: Sequence[int] | None = None,
        target_views: Sequence[int] | None = None,
        targets_include_inputs: bool = True,
        num_rays: int = 1024,
        full_view: bool = False,
        fixed_seed: int | None = None,
        camera_set: str = "random",
        allow_partial: bool = False,
        object_ray_fraction: float = 0.0,
        verify: bool = True,
    ) -> None:
        if camera_set not in CAMERA_SETS:
            raise ValueError(f"camera_set={camera_set!r}; allowed values are {list(CAMERA_SETS)}")
        self.root, self.part, self.allow_partial = root, part, allow_partial
        self.camera_set = camera_set
        self._verify = bool(verify)
        prefix = "" if camera_set == "random" else "fixed_"
        self._keys = {
            "pixels": f"{prefix}pixels", "segmentation": f"{prefix}segmentation",
            "cam_extrinsics": f"{prefix}cam_extrinsics", "cam_intrinsics": f"{prefix}cam_intrinsics",
        }
        td = self._open()
        missing = [k for k in self._keys.values() if k not in td.keys()]
        if missing:
            raise DatasetError(f"{root}/{part} has no {missing} (camera_set={camera_set!r}); keys: {sorted(td.keys())}")
        self.num_scenes = td.batch_size[0]
        _, self.num_views, self.height, self.width, _ = td.get(self._keys["pixels"]).shape
        V = self.num_views
        self.input_views = None if input_views is None else [int(v) for v in input_views]
        if self.input_views is not None:
            self._check_views("input_views", self.input_views)
            self.vi_range = (len(self.input_views), len(self.input_views))
        elif num_input_views == "all":
            self.vi_range = (V, V)
        elif isinstance(num_input_views, int):
            self.vi_range = (num_input_views, num_input_views)
        else:
            lo, hi = (int(x) for x in num_input_views)
            self.vi_range = (lo, hi)
        if not 1 <= self.vi_range[0] <= self.vi_range[1] <= V:
            raise ValueError(f"num_input_views={num_input_views!r} must lie in 1..{V} (the views per scene), low <= high")
        self.target_views = None if target_views is None else [int(v) for v in target_views]
        if self.target_views is not None:
            self._check_views("target_views", self.target_views)
        self.targets_include_inputs = bool(targets_include_inputs)
        if not self.targets_include_inputs and self.target_views is None and self.vi_range[1] >= V:
            raise ValueError(f"no view left for targets: {self.vi_range[1]} input views of {V} with "
                             "targets_include_inputs=false")
        if num_rays < 1:
            raise ValueError(f"num_rays must be >= 1, got {num_rays}")
        self.num_rays, self.full_view, self.fixed_seed = int(num_rays), bool(full_view), fixed_seed
        if not 0.0 <= float(object_ray_fraction) <= 1.0:
            raise ValueError(f"object_ray_fraction must lie in [0, 1], got {object_ray_fraction}")
        self.object_ray_fraction = float(object_ray_fraction)

    # --- storage --------------------------------------------------------------------------------------------
    def _open(self) -> TensorDict:
        td = getattr(self, "_td", None)
        if td is None:  # opened lazily per process: DataLoader workers map the files themselves
            td = load_dataset(self.root, self.part, allow_partial=self.allow_partial, verify=self._verify,
                              required_keys=())
            self._td, self._verify = td, False  # verified once: a reopening (DataLoader worker) checks sizes only
        return td

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_td", None)
        return state

    def _check_views(self, name: str, views: list[int]) -> None:
        bad = [v for v in views if not 0 <= v < self.num_views]
        if bad or len(set(views)) != len(views) or not views:
            raise ValueError(f"{name}={views} must be distinct view indices in 0..{self.num_views - 1}")

    def __len__(self) -> int:
        return self.num_scenes

    def __getitem__(self, index: int) -> TensorDict:
        return self.__getitems__([index])[0]

    # --- batching ---------------------------------------------------------------------------------------------
    def _generator(self, indices: torch.Tensor) -> torch.Generator | None:
        if self.fixed_seed is None:
            return None
        g = torch.Generator()
        g.manual_seed(hash((int(self.fixed_seed), tuple(indices.tolist()))) & ((1 << 62) - 1))
        return g

    def _choose_views(self, B: int, g) -> tuple[torch.Tensor, torch.Tensor]:
        """Input views ``[B,Vi]`` and the target-candidate mask ``[B,V]``."""
        V = self.num_views
        if self.input_views is not None:
            inputs = torch.tensor(self.input_views, dtype=torch.int64).expand(B, -1)
        else:
            lo, hi = self.vi_range
            vi = lo if lo == hi else int(torch.randint(lo, hi + 1, (1,), generator=g))
            inputs = torch.argsort(torch.rand(B, V, generator=g), dim=1)[:, :vi]
        mask = torch.zeros(B, V, dtype=torch.bool)
        if self.target_views is None:
            mask[:] = True
        else:
            mask[:, self.target_views] = True
        if not self.targets_include_inputs:
            mask.scatter_(1, inputs, False)
        if not mask.any(dim=1).all():
            raise ValueError(f"a scene has no target view left (target_views={self.target_views}, inputs "
                             f"{inputs.tolist()}, targets_include_inputs=false)")
        return inputs, mask

    @staticmethod
    def _object_rays(flat: torch.Tensor, seg: torch.Tensor, mask: torch.Tensor, n: int, g) -> torch.Tensor:
        """``flat`` [B,R] with its first ``n`` rays redrawn from object pixels of the allowed target views."""
        B, V = mask.shape
        objects = ((seg.reshape(B, V, -1) >= OBJECT_ID_OFFSET) & mask[:, :, None]).reshape(B, -1)
        has = objects.any(1)
        if has.any():
            flat = flat.clone()
            flat[has, :n] = torch.multinomial(objects[has].float(), n, replacement=True, generator=g)
        return flat

    def __getitems__(self, indices: Sequence[int]) -> TensorDict:
        td = self._open()
        idx = torch.as_tensor(list(indices), dtype=torch.int64)
        if idx.numel() and (idx.min() < 0 or idx.max() >= self.num_scenes):
            raise IndexError(f"scene indices must lie in 0..{self.num_scenes - 1}, got {idx.tolist()}")
        B, V, H, W = idx.numel(), self.num_views, self.height, self.width
        g = self._generator(idx)
        pixels = td.get(self._keys["pixels"])[idx]  # [B,V,H,W,3] uint8: one indexed read per key
        seg = td.get(self._keys["segmentation"])[idx]
        ext = td.get(self._keys["cam_extrinsics"])[idx]
        K = td.get(self._keys["cam_intrinsics"])[idx]
        inputs, mask = self._choose_views(B, g)
        rows = torch.arange(B)[:, None]
        out = {
            "input_pixels": pixels[rows, inputs].float().div_(255.0),
            "input_extrinsics": ext[rows, inputs],
            "input_intrinsics": K[rows, inputs],
            "object_factors": td.get("object_factors")[idx],
            "object_pos": td.get("object_pos")[idx],
            "scene_index": idx,
            "input_views": inputs.contiguous(),
        }
        if self.full_view:
            counts = mask.sum(1)
            if (counts != counts[0]).any():
                raise ValueError("full_view needs the same number of target views in every scene; fix input_views "
                                 "or allow targets_include_inputs")
            T = int(counts[0])
            views = torch.nonzero(mask)[:, 1].view(B, T)  # ascending view order per scene
            uv = pixel_grid(H, W).expand(B, T, H * W, 2)
            origins, dirs = get_rays(ext[rows, views], K[rows, views], uv)  # [B,T,HW,3]
            out["target_origins"] = origins.reshape(B, T * H * W, 3)
            out["target_dirs"] = dirs.reshape(B, T * H * W, 3)
            out["target_rgb"] = pixels[rows, views].reshape(B, T * H * W, 3).float().div_(255.0)
            out["target_seg"] = seg[rows, views].reshape(B, T * H * W).long()
            out["target_views"] = views
        else:
            R = self.num_rays
            view = torch.multinomial(mask.float(), R, replacement=True, generator=g)  # [B,R]
            pix = torch.randint(0, H * W, (B, R), generator=g)
            flat = view * (H * W) + pix
            n_obj = round(self.object_ray_fraction * R)
            if n_obj:
                flat = self._object_rays(flat, seg, mask, n_obj, g)
                view, pix = flat // (H * W), flat % (H * W)
            uv = torch.stack([(pix % W).float() + 0.5, (pix // W).float() + 0.5], dim=-1)  # [B,R,2]
            origins, dirs = get_rays(ext[rows, view], K[rows, view], uv[:, :, None, :])  # [B,R,1,3]
            out["target_origins"] = origins[:, :, 0]
            out["target_dirs"] = dirs[:, :, 0]
            out["target_rgb"] = torch.gather(pixels.reshape(B, V * H * W, 3), 1, flat[..., None].expand(B, R, 3)).float().div_(255.0)
            out["target_seg"] = torch.gather(seg.reshape(B, V * H * W), 1, flat).long()
        return TensorDict(out, batch_size=[B])


def make_loader(
    root,
    part: str = "train",
    batch_size: int = 8,
    shuffle: bool = True,
    num_workers: int = 0,
    drop_last: bool | None = None,
    seed: int | None = None,
    distributed: bool | None = None,
    **dataset_kwargs,
) -> DataLoader:
    """A ``DataLoader`` of :class:`MultiViewDataset` batches (TensorDicts with :data:`BATCH_KEYS`).

    ``dataset_kwargs`` go to :class:`MultiViewDataset`. ``seed`` fixes the shuffling order. Under
    ``torch.distributed`` (``distributed=None`` detects it) each rank reads its own shard through a
    ``DistributedSampler``; call ``loader.sampler.set_epoch(epoch)`` per epoch as usual.
    """
    dataset = MultiViewDataset(root, part, **dataset_kwargs)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if drop_last is None:
        drop_last = shuffle and len(dataset) >= batch_size
    if distributed is None:
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    sampler, generator = None, None
    if distributed:
        from torch.utils.data.distributed import DistributedSampler

        sampler = DistributedSampler(dataset, shuffle=shuffle, seed=seed or 0, drop_last=drop_last)
        shuffle = False
    elif seed is not None:
        generator = torch.Generator().manual_seed(int(seed))
    return DataLoader(
        dataset, batch_size=batch_size, shuffle=shuffle, sampler=sampler, num_workers=num_workers,
        collate_fn=_identity, drop_last=drop_last, generator=generator,
        persistent_workers=num_workers > 0,
    )


def infinite_batches(loader: DataLoader):
    """Cycle a loader forever (training by steps rather than epochs), advancing DistributedSampler epochs."""
    epoch = 0
    while True:
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        yield from loader
        epoch += 1

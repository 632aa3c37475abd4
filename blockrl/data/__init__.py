"""blockrl.data: multi-view datasets (franka3d, clevr3d): generation, storage, loading and ray sampling.

- Generate: ``blockrl-generate dataset=franka3d|clevr3d scale=tiny out=DIR`` or :func:`generate_dataset`.
- Storage (:mod:`blockrl.data.storage`): ``DIR/{train,test}/`` TensorDict memmaps (batch dim = scenes) with
  ``pixels [S,V,H,W,3] uint8``, ``segmentation [S,V,H,W] uint8``, ``cam_extrinsics [S,V,4,4]``,
  ``cam_intrinsics [S,V,3,3]``, ``object_factors [S,K,F] int64``, ``object_pos [S,K,3]``, ``ee_pos [S,3]``
  (franka3d; also ``fixed_*`` views) and ``DIR/manifest.json``.
- Segmentation ids, one scheme for both datasets: 0 background, 1 agent (robot; unused in clevr3d), 2+i object i.
- Integrity (:mod:`blockrl.data.integrity`): exact file sizes at every open, a crc32 per chunk of scenes verified
  by default; damage raises :class:`DatasetError` (one line), and rerunning ``blockrl-generate`` repairs it.
- Load: :func:`load_dataset` (read-only, validated TensorDict), :func:`make_loader` / :class:`MultiViewDataset`
  (pretraining batches, keys in :data:`BATCH_KEYS`), :func:`factor_table` (DCI factors aligned with objects).
- Rays: :func:`blockrl.data.rays.get_rays`, the one ray function.
"""
from blockrl.data.factors import factor_table
from blockrl.data.generate import generate_dataset
from blockrl.data.loader import BATCH_KEYS, MultiViewDataset, infinite_batches, make_loader
from blockrl.data.rays import get_rays, image_rays, pixel_grid
from blockrl.data.storage import DatasetError, DatasetWarning, load_dataset, read_manifest

__all__ = [
    "BATCH_KEYS", "DatasetError", "DatasetWarning", "MultiViewDataset", "factor_table", "generate_dataset",
    "get_rays", "image_rays", "infinite_batches", "load_dataset", "make_loader", "pixel_grid", "read_manifest",
]

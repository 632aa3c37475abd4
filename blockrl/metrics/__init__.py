"""blockrl.metrics: scene-model metrics (PSNR, FG-ARI, DCI, slot matching) and the RL metrics (Eq. 11-16)."""
from blockrl.metrics.ari import adjusted_rand_index, fg_ari, mean_ignoring_nan
from blockrl.metrics.dci import DCIResult, compute_dci, dci_scores, find_position_blocks, group_units
from blockrl.metrics.matching import SlotMatch, gather_slots, mask_iou, match_slots_to_objects, object_masks, slot_masks
from blockrl.metrics.psnr import mse_to_psnr, novel_views, psnr
from blockrl.metrics.rl import (
    METRIC_NAMES,
    average_object_distance,
    average_return,
    episode_metrics,
    format_mean_std,
    max_object_distance,
    mean_std_over_seeds,
    object_distances,
    object_progress,
    reward,
    success,
    success_fraction,
)

__all__ = [
    "adjusted_rand_index", "fg_ari", "mean_ignoring_nan",
    "DCIResult", "compute_dci", "dci_scores", "find_position_blocks", "group_units",
    "SlotMatch", "gather_slots", "mask_iou", "match_slots_to_objects", "object_masks", "slot_masks",
    "mse_to_psnr", "novel_views", "psnr",
    "METRIC_NAMES", "average_object_distance", "average_return", "episode_metrics", "format_mean_std",
    "max_object_distance", "mean_std_over_seeds", "object_distances", "object_progress", "reward", "success",
    "success_fraction",
]

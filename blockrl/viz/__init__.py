"""blockrl.viz: image grids and labels, segmentation colours, learning curves, rollout videos and the scene-model
analysis figures."""
from blockrl.viz.analysis import decomposition_figure, importance_heatmap, kmeans_figure, novel_view_figure, swap_figure
from blockrl.viz.curves import plot_curves, read_csv
from blockrl.viz.images import (
    colorize_segmentation,
    composite,
    crop_to_mask,
    image_grid,
    label,
    save_png,
    stack_vertical,
    to_uint8,
    upscale,
)
from blockrl.viz.video import save_video, tile_views

__all__ = [
    "decomposition_figure", "importance_heatmap", "kmeans_figure", "novel_view_figure", "swap_figure",
    "plot_curves", "read_csv",
    "colorize_segmentation", "composite", "crop_to_mask", "image_grid", "label", "save_png", "stack_vertical",
    "to_uint8", "upscale", "save_video", "tile_views",
]

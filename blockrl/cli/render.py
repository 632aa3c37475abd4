"""``blockrl-render``: look at the push task. Writes ``out/render.png`` (per view: start, its segmentation, goal, its
segmentation) and ``out/metrics.json`` (the sampled factors, positions and camera poses) for any ``env.split`` and
``env.cameras``::

    blockrl-render env.split=cg out=renders/cg
    blockrl-render env.cameras=random:4 env.image_size=128 out=renders/random
"""
from __future__ import annotations

import numpy as np
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from blockrl.utils.io import prepare_out, write_metrics


def render_episode(env, scale_up: int = 2) -> tuple[np.ndarray, dict]:
    """Reset ``env`` and lay out every view (start, start segmentation, goal, goal segmentation)."""
    from blockrl.envs.attributes import COLOR_NAMES, FACTOR_NAMES, SHAPES, SIZES
    from blockrl.envs.task import push_reward
    from blockrl.viz.images import colorize_segmentation, image_grid, upscale

    td = env.reset()
    goal_rgb, goal_seg = env.render_goal(segmentation=True)
    rgb = td["pixels"].numpy()
    seg = td["segmentation"].numpy() if "segmentation" in td.keys() else env.scene.render(env.cameras)[1]
    n_ids = env.num_objects + 2
    rows, labels = [], []
    for v, cam in enumerate(env.cameras):
        cells = [rgb[v], colorize_segmentation(seg[v], n_ids), goal_rgb[v], colorize_segmentation(goal_seg[v], n_ids)]
        rows.append([upscale(c, scale_up) for c in cells])
        labels.append(cam.name)
    grid = image_grid(rows, row_labels=labels, col_labels=["start", "segmentation", "goal", "goal segmentation"])
    factors = td["object_factors"].tolist()
    vocab = (SHAPES, SIZES, COLOR_NAMES)
    info = {
        "split": env.split,
        "objects": [{name: vocab[j][f[j]] for j, name in enumerate(FACTOR_NAMES)} for f in factors],
        "object_factors": factors,
        "object_pos": td["object_pos"].tolist(),
        "desired_goal": td["desired_goal"].tolist(),
        "ee_pos": td["ee_pos"].tolist(),
        "reward": float(push_reward(td["achieved_goal"].numpy(), td["desired_goal"].numpy())),
        "cameras": [cam.name for cam in env.cameras],
        "cam_extrinsics": td["cam_extrinsics"].tolist(),
        "cam_intrinsics": td["cam_intrinsics"].tolist(),
        "segmentation_ids_present": sorted(int(i) for i in np.unique(seg)),
        "goal_segmentation_ids_present": sorted(int(i) for i in np.unique(goal_seg)),
    }
    return grid, info


def job(cfg: DictConfig) -> dict:
    from blockrl.viz.images import save_png

    out = prepare_out(cfg.out)
    env_cfg = OmegaConf.to_container(cfg.env, resolve=True)
    env_cfg["render"] = True
    env = instantiate(env_cfg)
    episodes, files = [], []
    for e in range(int(cfg.episodes)):
        grid, info = render_episode(env, int(cfg.scale_up))
        name = "render.png" if e == 0 else f"render_{e}.png"
        save_png(out / name, grid)
        files.append(name)
        episodes.append(info)
    env.close()
    metrics = {"files": files, "episodes": episodes, "env": env_cfg}
    write_metrics(out, metrics)
    print(f"wrote {', '.join(str(out / f) for f in files)}")
    return metrics


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("render", job)

if __name__ == "__main__":
    main()

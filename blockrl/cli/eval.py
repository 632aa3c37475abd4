"""``blockrl-eval``: the evaluation grid of paper Tables 2 and 3 for trained policies.

    blockrl-eval run=runs/rl out=runs/rl/eval
    blockrl-eval run='[runs/rl-s0,runs/rl-s1,runs/rl-s2]' episodes=400 out=runs/rl/eval   # seeds = runs

Grid: env settings (ID = the training split, CG, CG (same color), OOD) x view settings (ID multi-view = the
training cameras, OOD multi-view = as many random unseen hemisphere cameras, ID single view = one training camera,
OOD single view = one random unseen camera). View settings only exist for image encoders; a state-encoder run is
evaluated on the env settings alone (view ``state``). Each cell runs ``episodes`` goals per seed with the
deterministic actor, computes the five metrics of Eq. 12-16 (:mod:`blockrl.metrics.rl`) per seed, and reports
mean +- std over seeds (several runs, or several evaluation seeds of one run) to ``out/eval.json``,
``out/metrics.json`` and ``out/eval.md``; rollout videos with the goal views beside the live views go to
``out/videos/``; the run's learning curve to ``out/learning_curve.png``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from blockrl.encoders.transform import encoder_kind
from blockrl.encoders import build_encoder
from blockrl.rl.envs import env_horizon, env_success_radius, make_env, per_objects
from blockrl.rl.evaluation import evaluate

VIEW_SETTINGS = ("id_multi", "ood_multi", "id_single", "ood_single")
VIEW_LABELS = {"id_multi": "ID Multi-View", "ood_multi": "OOD Multi-View", "id_single": "ID Single-View",
               "ood_single": "OOD Single-View", "state": "State"}


def load_run(run: str | Path):
    """``(config, encoder, actor)`` of a ``blockrl-train`` run folder (its ``checkpoint.pt``) or checkpoint file
    (``RUN/best.pt``: the weights at the run's best evaluation)."""
    from blockrl.policies import get_policy
    from blockrl.utils.io import load_checkpoint

    path = Path(run)
    ckpt_path = path / "checkpoint.pt" if path.is_dir() else path
    ckpt = load_checkpoint(ckpt_path)
    missing = [k for k in ("config", "loss") if k not in ckpt]
    if missing:
        raise ValueError(f"{ckpt_path} is not a blockrl-train checkpoint: it lacks {missing}")
    config = ckpt["config"]
    encoder = build_encoder({k: v for k, v in config["encoder"].items() if k != "layout"})
    if ckpt.get("layout"):  # the layout the policy was trained with, not whatever encoder.layout's file says now
        from blockrl.encoders.checkpoint import apply_layout
        from blockrl.encoders.layout import SlotLayout

        apply_layout(encoder, SlotLayout.from_dict(ckpt["layout"]), f"{ckpt_path} (its layout)")
    actor = get_policy(config["policy"]).make_actor(encoder.layout)
    weights = ckpt.get("actor")
    if weights is None:  # older checkpoints: the actor's live parameters inside TD3Loss's state
        prefix = "actor_network_params."
        weights = {k[len(prefix):]: v for k, v in ckpt["loss"].items() if k.startswith(prefix)}
    try:
        actor.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{ckpt_path}: the actor weights do not fit policy={config['policy'].get('_target_')} "
                         f"on this encoder's layout ({e})") from e
    actor.eval()
    if ckpt.get("normalizer") is not None:  # rl.normalize_slots: act on slots normalised as in training
        from blockrl.policies.normalizer import NormalizedActor, SlotNormalizer

        normalizer = SlotNormalizer(encoder.layout.slot_dim)
        normalizer.load_state_dict(ckpt["normalizer"])
        actor = NormalizedActor(actor, normalizer)
    return config, encoder, actor, ckpt


def view_overrides(setting: str, train_cameras, single_view: int) -> tuple[dict, Any]:
    """Env overrides (cameras) and the encoder's ``views`` for a view setting."""
    cams = list(train_cameras) if not isinstance(train_cameras, str) else train_cameras
    n = len(cams) if isinstance(cams, list) else int(str(cams).split(":")[1])
    if setting == "id_multi":
        return {"cameras": cams}, None
    if setting == "ood_multi":
        return {"cameras": f"random:{n}"}, None
    if setting == "id_single":
        if not 0 <= single_view < n:
            raise ValueError(f"single_view={single_view} but the run was trained with {n} cameras")
        return {"cameras": cams}, [single_view]
    if setting == "ood_single":
        return {"cameras": "random:1"}, None
    if setting == "state":
        return {}, None
    raise ValueError(f"unknown view setting {setting!r}; allowed values are {list(VIEW_SETTINGS)}")


@torch.no_grad()
def record_videos(env_cfg: dict, encoder, actor, horizon: int, overrides: dict, views, seed: int, n: int,
                  out_dir: Path, name: str, fmt: str = "gif") -> list[str]:
    """Roll out ``n`` episodes with images kept and write one video each: live views | goal views."""
    from blockrl.viz.video import save_video, tile_views

    env = make_env(env_cfg, encoder, num_envs=n, horizon=horizon, seed=seed, views=views, drop_images=False,
                   **{**overrides, "render": True})
    try:
        env.set_seed(seed)
        td = env.rollout(horizon, actor, break_when_any_done=False)
    finally:
        env.close()
    paths = []
    for e in range(n):
        frames = []
        for t in range(td.shape[1]):
            live = list(td["next", "pixels"][e, t].numpy())
            goal = list(td["next", "goal_pixels"][e, t].numpy())
            labels = [f"view {i}" for i in range(len(live))] + [f"goal {i}" for i in range(len(goal))]
            frames.append(tile_views(live + goal, labels=labels))
        paths.append(save_video(out_dir / f"{name}_ep{e}.{fmt}", frames, fps=3))
    return paths


def markdown_tables(summary: dict, env_settings: list[str], view_settings: list[str]) -> str:
    """Table 2 (five metrics x env settings, first view setting) and Table 3 (success x view x env)."""
    from blockrl.metrics.rl import METRIC_NAMES, format_mean_std

    first = view_settings[0]
    lines = [f"### Metrics ({VIEW_LABELS.get(first, first)})", "",
             "| metric | " + " | ".join(env_settings) + " |", "|---" * (len(env_settings) + 1) + "|"]
    for m in METRIC_NAMES:
        cells = [format_mean_std(summary[e][first][m]) for e in env_settings]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    if len(view_settings) > 1:
        lines += ["", "### Success rate by view setting", "",
                  "| views | " + " | ".join(env_settings) + " |", "|---" * (len(env_settings) + 1) + "|"]
        for v in view_settings:
            cells = [format_mean_std(summary[e][v]["success_rate"]) for e in env_settings]
            lines.append(f"| {VIEW_LABELS.get(v, v)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_task(config: dict, horizon: int | None = None) -> tuple[int, float]:
    """``(horizon, success radius)`` a run was trained for: ``horizon`` (eval's override), else the run's
    ``rl.eval_horizon``, else its env's; runs written before the env owned them kept them under ``rl``."""
    env_cfg, rl = config["env"], config["rl"]
    radius = float(rl["success_radius"]) if "success_radius" in rl else env_success_radius(env_cfg)
    train_horizon = rl.get("horizon") or env_horizon(env_cfg)
    return int(horizon or rl.get("eval_horizon") or per_objects(train_horizon, int(env_cfg.get("num_objects", 1)),
                                                                 "rl.horizon")), radius


def check_settings(c: dict) -> dict:
    """The env settings to evaluate (``settings`` picks some of ``env_settings``); bad names are refused."""
    env_settings = dict(c["env_settings"])
    if c.get("settings"):
        bad = [k for k in c["settings"] if k not in env_settings]
        if bad:
            raise ValueError(f"settings={bad} not in env_settings; allowed values are {list(env_settings)}")
        env_settings = {k: env_settings[k] for k in c["settings"]}
    bad_views = [v for v in c["view_settings"] if v not in VIEW_SETTINGS]
    if bad_views:
        raise ValueError(f"view_settings {bad_views} unknown; allowed values are {list(VIEW_SETTINGS)}")
    return env_settings


def evaluate_cell(c: dict, loaded, split: str, view: str, seed: int, out: Path, tag: str,
                  videos: int = 0) -> tuple[dict, list]:
    """One grid cell of one run and seed: its metrics, and (``videos`` > 0) that many rollout videos."""
    config, encoder, actor, _ = loaded
    env_cfg, rl = dict(config["env"]), config["rl"]
    horizon, radius = run_task(config, c.get("horizon"))
    overrides, views = view_overrides(view, env_cfg.get("cameras", ["front", "left", "right"]), int(c["single_view"]))
    if view == "id_multi" and rl.get("views") is not None:
        views = rl["views"]
    overrides["split"] = split
    env = make_env(env_cfg, encoder, num_envs=min(int(c["num_envs"]), int(c["episodes"])), horizon=horizon,
                   seed=seed, views=views, **overrides)
    try:
        metrics, _ = evaluate(env, actor, int(c["episodes"]), horizon, radius, seed=seed)
    finally:
        env.close()
    clips = []
    if videos > 0:
        try:
            clips = record_videos(env_cfg, encoder, actor, horizon, overrides, views, seed, videos,
                                  out / "videos", tag, c.get("video_format", "gif"))
        except Exception as e:  # noqa: BLE001 - videos need GL; the numbers must not depend on them
            print(f"[blockrl-eval] no video for {tag} ({type(e).__name__}: {e})")
    return metrics, clips


def plot_runs_curve(runs: list, out: Path) -> None:
    folders = [Path(r) if Path(r).is_dir() else Path(r).parent for r in runs]  # run=RUN/best.pt: RUN's curve
    if not (folders[0] / "train.csv").exists():
        return
    try:
        from blockrl.viz.curves import plot_curves

        plot_curves({f.name: str(f / "train.csv") for f in folders if (f / "train.csv").exists()},
                    out / "learning_curve.png", y=["train_success", "eval/success_rate"], x="frames")
    except Exception as e:  # noqa: BLE001
        print(f"[blockrl-eval] learning curve not drawn ({type(e).__name__}: {e})")


def _main(cfg) -> dict:
    from omegaconf import OmegaConf
    from tqdm import tqdm

    from blockrl.metrics.rl import mean_std_over_seeds
    from blockrl.utils.io import atomic_write_bytes, atomic_write_json, prepare_out, write_metrics

    c = OmegaConf.to_container(cfg, resolve=True)
    out = prepare_out(c["out"])
    runs = c["run"] if isinstance(c["run"], list) else [c["run"]]
    if not runs or any(r in (None, "", "???") for r in runs):
        raise ValueError("run=DIR (a blockrl-train output folder) or run='[DIR1,DIR2]' is required")
    torch.set_num_threads(int(c.get("threads") or torch.get_num_threads()))
    env_settings = check_settings(c)
    loaded = [load_run(r) for r in runs]
    kind = encoder_kind(loaded[0][1])
    view_settings = ["state"] if kind == "state" else list(c["view_settings"])
    seeds = int(c["seeds"])
    per_seed: dict = {e: {v: [] for v in view_settings} for e in env_settings}
    cells = [(e, v, r, s) for e in env_settings for v in view_settings for r in range(len(loaded))
             for s in range(seeds)]
    videos = []
    for env_name, view, r, s in tqdm(cells, desc="blockrl-eval", disable=not c.get("progress", True)):
        seed = int(c["seed"]) + 1000 * s + 100_000 * r
        first = r == 0 and s == 0  # videos of the first run's first seed only
        metrics, clips = evaluate_cell(c, loaded[r], env_settings[env_name], view, seed, out,
                                       f"{env_settings[env_name]}_{view}", int(c.get("videos", 0)) if first else 0)
        per_seed[env_name][view].append({**metrics, "run": str(runs[r]), "seed": seed})
        videos += clips
    summary = {e: {v: mean_std_over_seeds([{k: x for k, x in m.items() if k not in ("run", "seed")} for m in ms])
                   for v, ms in vs.items()} for e, vs in per_seed.items()}
    table = markdown_tables(summary, list(env_settings), view_settings)
    result = {"summary": summary, "per_seed": per_seed, "runs": [str(r) for r in runs], "episodes": int(c["episodes"]),
              "seeds_per_run": seeds, "env_settings": env_settings, "view_settings": view_settings,
              "encoder": kind, "videos": videos}
    atomic_write_json(out / "eval.json", result)
    atomic_write_bytes(out / "eval.md", table.encode())
    plot_runs_curve(runs, out)
    write_metrics(out, {"summary": summary, "episodes": int(c["episodes"]), "seeds": seeds * len(runs),
                        "encoder": kind, "table_md": str(out / "eval.md")})
    print(table)
    id_cell = summary.get(next(iter(env_settings)), {}).get(view_settings[0], {})
    sr = id_cell.get("success_rate")
    score = f", {next(iter(env_settings))}/{view_settings[0]} success {sr['mean']:.3f} +- {sr['std']:.3f}" if sr else ""
    print(f"[blockrl-eval] {len(cells)} cells ({len(runs)} run(s) x {seeds} seed(s)){score} -> {out / 'eval.md'}")
    return result


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("eval", _main)

if __name__ == "__main__":
    main()

"""``blockrl-generate``: render a multi-view dataset (franka3d or clevr3d) into ``out=DIR``.

    blockrl-generate dataset=franka3d scale=tiny out=data/franka3d-tiny
    blockrl-generate dataset=clevr3d scale=small workers=2 out=data/clevr3d-small

Deterministic for a seed, resumable (rerun the same command), refuses a directory holding another config
unless ``overwrite=true``. Rerunning it on a finished dataset checks every chunk's checksum and regenerates
exactly the damaged chunks (truncated or corrupted files), byte-identically, and says which. Writes
``out/metrics.json`` (counts, timing, bytes per scene, repaired chunks), ``out/preview.png`` and
``out/generate.csv`` (one row per committed chunk; also wandb, offline, with ``wandb=true``).
"""
from __future__ import annotations

from omegaconf import DictConfig, OmegaConf

from blockrl.data.generate import generate_dataset
from blockrl.data.preview import save_preview
from blockrl.data.storage import load_dataset
from blockrl.utils.io import prepare_out, write_metrics
from blockrl.utils.logging import RunLogger


def run(cfg: DictConfig) -> dict:
    out = prepare_out(cfg.out)
    logger = RunLogger(out, "generate", OmegaConf.to_container(cfg, resolve=True), use_wandb=bool(cfg.wandb),
                       resume=True)
    try:
        metrics = generate_dataset(
            cfg.dataset, out, seed=int(cfg.seed), workers=int(cfg.workers), chunk_size=int(cfg.chunk_size),
            overwrite=bool(cfg.overwrite), max_scenes=cfg.max_scenes, progress=bool(cfg.progress), log=logger.log,
        )
    finally:
        logger.close()
    metrics["scale"] = OmegaConf.select(cfg, "scale.name")
    if metrics["complete"] and cfg.preview:
        td = load_dataset(out, "train", verify=False)  # its checksums were just computed or checked
        path = save_preview(td, out / "preview.png", num_scenes=int(cfg.preview_scenes),
                            title=f"{metrics['dataset']} ({metrics['scale']}), train scenes 0..")
        metrics["preview"] = str(path)
    write_metrics(out, metrics)
    return metrics


def job(cfg: DictConfig) -> None:
    metrics = run(cfg)
    print(summary(metrics))


def _chunks(chunks: list[dict]) -> str:
    return ", ".join(f"{c['part']} scenes {c['scenes'][0]}-{c['scenes'][1] - 1} ({'/'.join(c['keys'])})"
                     for c in chunks)


def summary(metrics: dict) -> str:
    """The one-line report: state, scenes rendered, and any repaired or still damaged chunks."""
    if metrics["complete"]:
        done = "complete"
    elif metrics.get("unrepaired_chunks"):
        done = "damaged"
    else:
        done = f"partial {metrics['committed']} (rerun to resume)"
    line = (f"[blockrl-generate] {metrics['dataset']} -> {metrics['out']}: {done}, "
            f"{metrics['generated_this_run']} scenes in {metrics['seconds']:.1f}s")
    repaired, left = metrics.get("repaired_chunks", []), metrics.get("unrepaired_chunks", [])
    if repaired:
        line += f"; repaired {len(repaired)} damaged chunk(s): {_chunks(repaired)}"
    if left:
        line += f"; {len(left)} damaged chunk(s) still to repair (rerun): {_chunks(left)}"
    if metrics.get("resized_files"):
        line += f"; fixed the size of {len(metrics['resized_files'])} file(s)"
    if metrics.get("checksums_added"):
        line += "; added per-chunk checksums"
    return line


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("generate", job)

if __name__ == "__main__":
    main()

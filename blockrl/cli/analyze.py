"""``blockrl-analyze``: metrics and figures of a pretrained scene model (paper Sec. 4.1, App. B.1, B.2).

    blockrl-analyze checkpoint=runs/enc/checkpoint.pt data=data/franka3d-tiny out=runs/enc/analysis

On the first ``num_scenes`` scenes of the dataset's ``part`` it encodes the first ``num_input_views`` views
(multi-view) and, for Table 7, the first view alone (single-view), renders every *other* view in full and writes:

- ``metrics.json``: PSNR and FG-ARI on the novel views (``fg_ari_objects``: objects only, agent left out too),
  DCI (D, C, I, the importance matrix), per setting (``multi_view``, ``single_view``), the position blocks and
  the k-means cluster/factor agreement;
- ``novel_views.png`` (GT vs prediction, segments), ``decomposition.png`` (per-slot shares), ``block_swaps.png``
  (the block most important for each factor swapped between two objects, re-rendered from novel views; Fig. 3),
  ``kmeans/block_<m>.png`` (clusters of each block with object crops; Fig. 9), ``importance.png`` (Fig. 10),
  ``importance_single_view.png``, and ``pretrain_curves.png`` when ``pretrain.csv`` lies beside the checkpoint;
- ``layout.json``: the model's SlotLayout with, for layouts with blocks (block-slot models), the blocks that DCI
  finds dominated by x, y as ``position_blocks`` (which the Block Transformer policy reads), and the analysis
  summary behind them. ``blockrl-train encoder.checkpoint=CKPT encoder.layout=OUT`` adopts it. The checkpoint is
  only read: no stage rewrites another stage's files.

Objects are matched to slots by Hungarian matching of mask IoU on the novel views; objects not visible in any
novel view are left out of DCI and k-means. Layouts without blocks (OSRT) are analysed with ``dci.num_blocks``
contiguous pseudo-blocks of their slots, and their ``layout.json`` is their own layout.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from blockrl.metrics import (
    DCIResult,
    compute_dci,
    fg_ari,
    find_position_blocks,
    gather_slots,
    match_slots_to_objects,
    mean_ignoring_nan,
    novel_views,
    psnr,
)
from blockrl.encoders.layout import LAYOUT_FILE, write_layout_file
from blockrl.utils.io import prepare_out, resolve_device, write_metrics
from blockrl.viz.analysis import decomposition_figure, importance_heatmap, kmeans_figure, novel_view_figure, swap_figure
from blockrl.viz.images import composite, crop_to_mask, save_png, stack_vertical

MATCH_MODES = ("auto", "objects", "all")


@dataclass
class Collected:
    """What one pass over the scenes gathers (one view setting)."""

    psnr: list[float] = field(default_factory=list)  # per scene
    fg_ari: list[float] = field(default_factory=list)
    fg_ari_objects: list[float] = field(default_factory=list)  # agent left out too
    codes: list[np.ndarray] = field(default_factory=list)  # per visible object [D]
    factors: list[np.ndarray] = field(default_factory=list)  # [F']
    crops: list[np.ndarray] = field(default_factory=list)  # [c, c, 3] uint8
    iou: list[float] = field(default_factory=list)
    figures: list[dict] = field(default_factory=list)  # a few scenes kept whole for the pictures
    factor_names: tuple[str, ...] = ()

    def summary(self) -> dict:
        return {
            "psnr": float(np.mean(self.psnr)) if self.psnr else float("nan"),
            "fg_ari": mean_ignoring_nan(torch.tensor(self.fg_ari)) if self.fg_ari else float("nan"),
            "fg_ari_objects": mean_ignoring_nan(torch.tensor(self.fg_ari_objects)) if self.fg_ari_objects else float("nan"),
            "num_scenes": len(self.psnr),
            "num_objects": len(self.codes),
            "mean_match_iou": float(np.mean(self.iou)) if self.iou else float("nan"),
            # objects whose matched slot owns some of their rays (else DCI reads arbitrary slots)
            "match_overlap_frac": float(np.mean(np.asarray(self.iou) > 0)) if self.iou else float("nan"),
        }


def candidate_slots(model, mode: str) -> list[int]:
    """Slots that may be matched to objects: the layout's object slots for a model trained with slot roles
    (block-slot, or mask losses), every slot for OSRT (whose slots have no roles)."""
    if mode not in MATCH_MODES:
        raise ValueError(f"match_slots={mode!r}; allowed values are {list(MATCH_MODES)}")
    layout = model.layout
    if mode == "auto":
        cfg = getattr(model, "config", {}) or {}
        has_roles = layout.num_blocks is not None or cfg.get("lambda_bg", 0) or cfg.get("lambda_agent", 0)
        mode = "objects" if has_roles else "all"
    return list(layout.objects) if mode == "objects" else list(range(layout.num_slots))


def display_ids(layout, match: list[int], with_roles: bool) -> np.ndarray:
    """Segmentation id to draw each slot with, so slot masks and ground-truth segments share colours: the slot
    matched to object k gets id 2+k, background/agent slots (models with roles) 0/1, any other slot 2+K+j."""
    k = len(match)
    ids = np.full(layout.num_slots, -1, dtype=np.int64)
    for o, s in enumerate(match):
        ids[s] = 2 + o
    if with_roles:
        for s in layout.background:
            ids[s] = 0 if ids[s] < 0 else ids[s]
        for s in layout.agent:
            ids[s] = 1 if ids[s] < 0 else ids[s]
    rest = np.flatnonzero(ids < 0)
    ids[rest] = 2 + k + np.arange(rest.size)
    return ids


def slot_names(model) -> list[str]:
    lay = model.layout
    names = []
    for i in range(lay.num_slots):
        names.append("bg" if i in lay.background else "agent" if i in lay.agent else f"slot {i}")
    return names


def _object_crop(views, weight, slot_mask, object_mask, size: int) -> np.ndarray:
    """The object image ``y_n`` of App. B.1: the ground-truth view where the slot owns most rays, weighted by
    the slot's mixer weights and cropped to its mask; if the slot owns no ray (an untrained or failed slot),
    the view where the object is most visible, cropped to the object."""
    area = slot_mask.flatten(1).sum(1)
    if int(area.max()) > 0:
        v = int(area.argmax())
        return crop_to_mask(composite(views[v], weight[v]), slot_mask[v], size)
    v = int(object_mask.flatten(1).sum(1).argmax())
    return crop_to_mask(views[v], object_mask[v], size)


@torch.no_grad()
def collect(model, ds, scenes: list[int], batch_size: int, candidates: list[int], keep: int, crop: int,
            device: torch.device, ignore_ids) -> Collected:
    """Encode, render the novel views, score and match every scene of ``scenes``."""
    from blockrl.data.factors import factor_table

    out = Collected()
    h, w = ds.height, ds.width
    for start in tqdm(range(0, len(scenes), batch_size), desc="analyze", unit="batch", leave=False):
        b = ds.__getitems__(scenes[start:start + batch_size]).to(device)
        slots = model.encode(b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
        rgb, weights = model.render(slots, b["target_origins"], b["target_dirs"])
        rgb = rgb.clamp(0, 1)
        seg = b["target_seg"]
        out.psnr += psnr(rgb, b["target_rgb"]).tolist()
        out.fg_ari += fg_ari(weights, seg, ignore_ids).tolist()
        out.fg_ari_objects += fg_ari(weights, seg, sorted({*ignore_ids, 0, 1})).tolist()
        values, names = factor_table(b.cpu())
        out.factor_names = tuple(names)
        k = values.shape[1]
        match = match_slots_to_objects(weights, seg, k, candidate_slots=candidates)
        matched = gather_slots(slots, match.slot_index).cpu()
        nb, t = rgb.shape[0], b["target_views"].shape[1]
        rgb_v = rgb.view(nb, t, h, w, 3).cpu()
        gt_v = b["target_rgb"].view(nb, t, h, w, 3).cpu()
        w_v = weights.view(nb, t, h, w, -1).cpu()
        arg_v = w_v.argmax(-1)
        seg_v = seg.view(nb, t, h, w).cpu()
        for i in range(nb):
            for o in range(k):
                if not match.visible[i, o]:
                    continue
                s = int(match.slot_index[i, o])
                out.codes.append(matched[i, o].numpy())
                out.factors.append(values[i, o].numpy())
                out.iou.append(float(match.iou[i, o]))
                out.crops.append(_object_crop(gt_v[i], w_v[i, ..., s], arg_v[i] == s, seg_v[i] == 2 + o, crop))
            if len(out.figures) < keep:
                out.figures.append({
                    "scene": int(b["scene_index"][i]),
                    "inputs": b["input_pixels"][i].cpu().numpy(),
                    "targets": gt_v[i].numpy(), "preds": rgb_v[i].numpy(), "weights": w_v[i].numpy(),
                    "seg": seg[i].view(t, h, w).cpu().numpy(), "slots": slots[i].cpu(),
                    "origins": b["target_origins"][i].cpu(), "dirs": b["target_dirs"][i].cpu(),
                    "match": match.slot_index[i].tolist(), "visible": match.visible[i].tolist(),
                    "match_iou": match.iou[i].tolist(),
                })
    return out


def run_dci(col: Collected, num_blocks: int, dcfg) -> DCIResult | None:
    """DCI of the matched slots; ``None`` (with the reason in the metrics) when there are too few objects."""
    if len(col.codes) < 8:
        return None
    from blockrl.data.factors import is_categorical

    names = list(col.factor_names)
    return compute_dci(
        np.stack(col.codes), np.stack(col.factors), num_blocks, factor_names=names,
        continuous=[not is_categorical(n) for n in names], num_bins=int(dcfg.num_bins),
        train_frac=float(dcfg.train_frac), n_estimators=int(dcfg.n_estimators), max_depth=int(dcfg.max_depth),
        seed=int(dcfg.seed),
    )


@torch.no_grad()
def block_swaps(model, fig: dict, importance: np.ndarray, factor_names: list[str], num_blocks: int,
                num_views: int, h: int, w: int, device: torch.device) -> tuple[np.ndarray, dict] | None:
    """Swap, between the scene's two best-matched visible objects, the block most important for each factor."""
    vis = [o for o, v in enumerate(fig["visible"]) if v]
    if len(vis) < 2:
        return None
    a, b = sorted(vis, key=lambda o: -fig["match_iou"][o])[:2]
    sa, sb = fig["match"][a], fig["match"][b]
    slots = fig["slots"]
    d = slots.shape[-1] // num_blocks
    variants, names = [slots], ["original"]
    for j, f in enumerate(factor_names):
        m = int(np.argmax(importance[:, j]))
        z = slots.clone()
        z[[sa, sb], m * d:(m + 1) * d] = slots[[sb, sa], m * d:(m + 1) * d]
        variants.append(z)
        names.append(f"{f}: b{m}")
    z = slots.clone()
    z[[sa, sb]] = slots[[sb, sa]]
    variants.append(z)
    names.append("whole slot")
    t = fig["targets"].shape[0]
    nv = min(num_views, t)
    rays = slice(0, nv * h * w)
    batch = torch.stack(variants).to(device)
    o = fig["origins"][rays].expand(len(variants), -1, -1).to(batch.device)
    dvec = fig["dirs"][rays].expand(len(variants), -1, -1).to(batch.device)
    rgb, _ = model.render(batch, o, dvec)
    rgb = rgb.clamp(0, 1).view(len(variants), nv, h, w, 3).cpu().numpy()
    rows = [[rgb[c, v] for c in range(len(variants))] for v in range(nv)]
    img = swap_figure(rows, [f"novel {v}" for v in range(nv)], names)
    info = {"scene": fig["scene"], "objects": [a, b], "slots": [sa, sb], "columns": names}
    return img, info


def kmeans_blocks(col: Collected, num_blocks: int, kcfg, seed: int, out_dir: Path) -> dict:
    """K-means (k clusters) of each block over the matched objects; one PNG per block and the NMI of the
    clusters with each ground-truth factor (which attribute a block's clusters follow)."""
    from sklearn.cluster import KMeans
    from sklearn.metrics import normalized_mutual_info_score

    from blockrl.data.factors import is_categorical

    codes = np.stack(col.codes)
    factors = np.stack(col.factors)
    dim = codes.shape[1]
    bd = dim // num_blocks
    out_dir.mkdir(parents=True, exist_ok=True)
    result = {}
    for m in range(num_blocks):
        x = codes[:, m * bd:(m + 1) * bd]
        k = min(int(kcfg.k), np.unique(x, axis=0).shape[0])  # no more clusters than distinct codes
        km = KMeans(n_clusters=k, n_init=4, random_state=seed).fit(x)
        dist = np.linalg.norm(x - km.cluster_centers_[km.labels_], axis=1)
        rows, labels = [], []
        for c in range(k):
            members = np.flatnonzero(km.labels_ == c)
            members = members[np.argsort(dist[members])][: int(kcfg.examples)]
            rows.append([col.crops[i] for i in members])
            labels.append(f"cluster {c} ({int((km.labels_ == c).sum())})")
        nmi = {}
        for j, name in enumerate(col.factor_names):
            y = factors[:, j]
            if not is_categorical(name):
                y = np.digitize(y, np.quantile(y, np.linspace(0, 1, k + 1)[1:-1]))
            nmi[name] = float(normalized_mutual_info_score(y.astype(np.int64), km.labels_))
        best = max(nmi, key=nmi.get)
        save_png(out_dir / f"block_{m}.png", kmeans_figure(rows, labels, title=f"block {m}: clusters follow {best} (NMI {nmi[best]:.2f})"))
        result[f"block_{m}"] = {"nmi": nmi, "best_factor": best}
    return result


def view_settings(cfg: DictConfig, num_views: int) -> tuple[list[int], list[int], dict[str, list[int]]]:
    """``(input views, novel views, {setting: input views})`` of the multi- and single-view settings."""
    n_in = int(cfg.num_input_views)
    if not 1 <= n_in < num_views:
        raise ValueError(f"num_input_views={n_in} must lie in 1..{num_views - 1}: the dataset has {num_views} views "
                         "per scene and at least one must stay novel")
    inputs = list(range(n_in))
    settings = {"multi_view": inputs, "single_view": [int(cfg.single_view)]}
    if settings["single_view"][0] not in inputs:
        raise ValueError(f"single_view={cfg.single_view} must be one of the multi-view inputs {inputs}, so both "
                         "settings render the same novel views")
    return inputs, novel_views(num_views, inputs), settings


@dataclass
class _Analysis:
    """What the stages of one analysis share."""

    cfg: DictConfig
    model: Any
    out: Path
    ckpt: Path
    device: torch.device
    num_blocks: int
    candidates: list[int]
    height: int
    width: int
    metrics: dict
    files: list = field(default_factory=list)


def _score_settings(a: _Analysis, settings: dict, targets: list[int], scenes: list[int], ignore: list[int]):
    """Collect every view setting and its DCI into ``a.metrics``; ``({setting: Collected}, {setting: DCI})``."""
    from blockrl.data.loader import MultiViewDataset

    cfg = a.cfg
    results: dict[str, Collected] = {}
    dcis: dict[str, DCIResult | None] = {}
    for name, views in settings.items():
        ds = MultiViewDataset(cfg.data, cfg.part, input_views=views, target_views=targets, full_view=True)
        keep = int(cfg.figures.scenes) if name == "multi_view" else 0
        col = collect(a.model, ds, scenes, int(cfg.batch_size), a.candidates, keep, int(cfg.kmeans.crop), a.device,
                      ignore)
        results[name] = col
        s = col.summary()
        dci = run_dci(col, a.num_blocks, cfg.dci)
        dcis[name] = dci
        if dci is None:
            s.update(D=None, C=None, I=None, dci_error=f"only {len(col.codes)} visible matched objects (need 8)")
        else:
            s.update(D=dci.disentanglement, C=dci.completeness, I=dci.informativeness, dci=dci.to_dict(),
                     probe_train_accuracy=float(dci.train_accuracy.mean()),
                     probe_test_accuracy=float(dci.test_accuracy.mean()))
        a.metrics[name] = s
    table_keys = ("psnr", "fg_ari", "fg_ari_objects", "D", "C", "I")  # Table 1's columns, object-only FG-ARI too
    a.metrics.update({k: a.metrics["multi_view"][k] for k in table_keys})
    a.metrics.update({k: a.metrics["multi_view"].get(k) for k in ("probe_train_accuracy", "probe_test_accuracy")})
    a.metrics["table7"] = {n: {k: a.metrics[n][k] for k in table_keys} for n in settings}
    return results, dcis


def _scene_figures(a: _Analysis, multi: Collected) -> None:
    """``novel_views.png`` (GT, prediction, segments) and ``decomposition.png`` of the kept scenes."""
    if not multi.figures:
        return
    layout = a.model.layout
    nv_figs, dec_rows = [], []
    for fig in multi.figures:
        t = fig["targets"].shape[0]
        per_view = [float(psnr(torch.from_numpy(fig["preds"][j:j + 1]), torch.from_numpy(fig["targets"][j:j + 1]))[0])
                    for j in range(t)]
        ids = display_ids(layout, fig["match"], a.candidates == list(layout.objects))
        nv_figs.append(novel_view_figure(list(fig["inputs"]), list(fig["targets"]), list(fig["preds"]),
                                         list(fig["seg"]), list(ids[fig["weights"].argmax(-1)]), per_view,
                                         title=f"scene {fig['scene']}"))
        nd = min(t, int(a.cfg.figures.views))
        dec_rows.append(decomposition_figure(list(fig["preds"][:nd]), list(fig["weights"][:nd]), slot_names(a.model),
                                             targets=list(fig["targets"][:nd])))
    a.files.append(save_png(a.out / "novel_views.png", stack_vertical(nv_figs, pad=10)))
    a.files.append(save_png(a.out / "decomposition.png", stack_vertical(dec_rows, pad=10)))


def _importance_figures(a: _Analysis, dcis: dict) -> None:
    """``importance.png`` (multi-view) and ``importance_<setting>.png``: the DCI importance matrices (Fig. 10)."""
    for name, dci in dcis.items():
        if dci is None:
            continue
        suffix = "" if name == "multi_view" else f"_{name}"
        title = (f"feature importance ({name.replace('_', '-')}): D {dci.disentanglement:.2f} "
                 f"C {dci.completeness:.2f} I {dci.informativeness:.2f}")
        a.files.append(importance_heatmap(dci.importance.T, dci.factor_names, [f"b{m}" for m in range(a.num_blocks)],
                                          a.out / f"importance{suffix}.png", title=title))


def _swaps_and_kmeans(a: _Analysis, multi: Collected, dci: DCIResult) -> None:
    """``block_swaps.png`` (Fig. 3) and ``kmeans/block_<m>.png`` (Fig. 9) with their numbers in the metrics."""
    swaps = []
    for fig in multi.figures:
        res = block_swaps(a.model, fig, dci.importance, dci.factor_names, a.num_blocks, int(a.cfg.figures.views),
                          a.height, a.width, a.device)
        if res is not None:
            swaps.append(res)
    if swaps:
        a.files.append(save_png(a.out / "block_swaps.png", stack_vertical([s[0] for s in swaps], pad=12)))
        a.metrics["block_swaps"] = [s[1] for s in swaps]
    if len(multi.codes) >= 2:
        a.metrics["kmeans"] = kmeans_blocks(multi, a.num_blocks, a.cfg.kmeans, int(a.cfg.seed), a.out / "kmeans")
        a.files.extend(sorted(str(p) for p in (a.out / "kmeans").glob("block_*.png")))


def position_note(m: dict) -> str:
    """`` (x, y R^2 0.81 from them, 0.93 from the whole slot)`` for the closing line, when it was measured."""
    r = m.get("position_r2")
    return "" if not r else f" (x, y R^2 {r['r2_blocks']:.2f} from them, {r['r2_all_units']:.2f} from the whole slot)"


def _position_r2(a: _Analysis, multi: Collected) -> None:
    """``position_r2``: how well the chosen position blocks hold the objects' x, y on the analysed scenes (what BT
    reads positions from once matching has left them out), beside the whole slot's R^2."""
    blocks, names = a.metrics.get("position_blocks"), list(multi.factor_names)
    if not blocks or "x" not in names or "y" not in names or len(multi.codes) < 8:
        return
    from blockrl.metrics.dci import position_r2

    d = a.cfg.dci
    factors = np.stack(multi.factors)
    xy = factors[:, [names.index("x"), names.index("y")]].astype(np.float64)
    a.metrics["position_r2"] = position_r2(np.stack(multi.codes), xy, blocks, a.num_blocks, float(d.train_frac),
                                           int(d.n_estimators), int(d.max_depth), int(d.seed))


def _write_layout(a: _Analysis, dci: DCIResult | None) -> None:
    """``OUT/layout.json``: the model's layout with the position blocks DCI finds dominated by x and y (layouts
    with blocks), and the summary behind them; ``blockrl-train encoder.layout=OUT`` adopts it. The checkpoint is
    never written."""
    layout = a.model.layout
    analysis: dict[str, Any] = {"checkpoint": str(a.ckpt), "analysis_dir": str(a.out), "position_blocks": None}
    if dci is not None and "x" in dci.factor_names and "y" in dci.factor_names:
        blocks, fallback = find_position_blocks(dci.importance, dci.factor_names, ("x", "y"),
                                                float(a.cfg.dci.position_threshold))
        a.metrics["position_blocks"] = blocks
        a.metrics["position_blocks_fallback"] = fallback
        analysis.update(position_blocks=blocks, position_blocks_fallback=fallback,
                        dci={k: a.metrics["multi_view"][k] for k in ("D", "C", "I")},
                        importance=dci.importance.tolist(), factor_names=dci.factor_names)
        if layout.num_blocks is not None:
            layout = layout.with_position_blocks(blocks)
    if layout.num_blocks is None:
        analysis["note"] = "layout has no blocks (OSRT): it is the model's own, position blocks are pseudo-blocks"
    elif analysis["position_blocks"] is None:
        analysis["note"] = "no position blocks found (DCI needs 8 visible objects and x, y factors): layout unchanged"
    write_layout_file(a.out, layout, analysis)
    a.metrics["layout"] = layout.to_dict()
    a.metrics["layout_file"] = LAYOUT_FILE


def _pretrain_curves(a: _Analysis) -> None:
    """``pretrain_curves.png`` (Fig. 11) when the checkpoint has its ``pretrain.csv`` beside it."""
    log = a.ckpt.parent / "pretrain.csv"
    if not log.is_file():
        return
    from blockrl.viz.curves import plot_curves

    try:
        a.files.append(plot_curves(log, a.out / "pretrain_curves.png", y=list(a.cfg.curves), title="pretraining"))
    except (KeyError, ValueError) as e:
        a.metrics["curves_note"] = f"pretraining curves not drawn: {e}"


def _setup(cfg: DictConfig, model) -> tuple[_Analysis, Any]:
    """The model on its device, the dataset probe and the metrics' header; ``(analysis state, probe)``."""
    from blockrl.data.loader import MultiViewDataset
    from blockrl.encoders.checkpoint import load_encoder

    out = prepare_out(cfg.out)
    ckpt = Path(str(cfg.checkpoint)).expanduser()
    device = resolve_device(cfg.device)
    torch.manual_seed(int(cfg.seed))
    model = (load_encoder(ckpt, map_location=device) if model is None else model).to(device).eval()
    layout = model.layout
    num_blocks = layout.num_blocks or int(cfg.dci.num_blocks)
    if layout.slot_dim % num_blocks:
        raise ValueError(f"dci.num_blocks={num_blocks} does not divide the slot size {layout.slot_dim}")
    probe = MultiViewDataset(cfg.data, cfg.part, num_input_views=1, full_view=True)
    a = _Analysis(cfg, model, out, ckpt, device, num_blocks, candidate_slots(model, str(cfg.match_slots)),
                  probe.height, probe.width, {})
    return a, probe


def run_analysis(cfg: DictConfig, model=None) -> dict:
    """The analysis of ``cfg`` (analyze.yaml) into ``cfg.out``; ``model`` analyses an in-memory encoder instead of
    loading ``cfg.checkpoint``. Reads the checkpoint, never writes it: the layout goes to ``out/layout.json``."""
    t0 = time.time()
    a, probe = _setup(cfg, model)
    inputs, targets, settings = view_settings(cfg, probe.num_views)
    n = probe.num_scenes if cfg.num_scenes is None else min(int(cfg.num_scenes), probe.num_scenes)
    ignore = [int(i) for i in cfg.fg_ignore_ids]
    a.metrics.update({
        "checkpoint": str(a.ckpt), "data": str(cfg.data), "part": cfg.part, "num_views": probe.num_views,
        "input_views": inputs, "novel_views": targets, "candidate_slots": a.candidates, "num_blocks": a.num_blocks,
        "has_blocks": a.model.layout.num_blocks is not None, "fg_ignore_ids": ignore,
    })
    results, dcis = _score_settings(a, settings, targets, list(range(n)), ignore)
    multi, dci = results["multi_view"], dcis["multi_view"]
    _scene_figures(a, multi)
    _importance_figures(a, dcis)
    if dci is not None:
        _swaps_and_kmeans(a, multi, dci)
    _write_layout(a, dci)
    _position_r2(a, multi)
    _pretrain_curves(a)
    a.metrics["files"] = [str(Path(f).relative_to(a.out)) for f in a.files]
    a.metrics["wall_s"] = time.time() - t0
    write_metrics(a.out, a.metrics)
    return a.metrics


def job(cfg: DictConfig) -> None:
    for key in ("checkpoint", "data"):
        if OmegaConf.is_missing(cfg, key):
            raise ValueError(f"{key}=... is required (blockrl-analyze checkpoint=runs/enc/checkpoint.pt "
                             "data=DIR out=DIR)")
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    m = run_analysis(cfg)
    print(f"[blockrl-analyze] PSNR {m['psnr']:.2f}  FG-ARI {m['fg_ari']:.3f}  object FG-ARI {m['fg_ari_objects']:.3f}  "
          f"D {_num(m['D'])}  C {_num(m['C'])}  I {_num(m['I'])}{probe_note(m)}  "
          f"position blocks {m.get('position_blocks')}{position_note(m)} -> {cfg.out}/metrics.json, "
          f"{cfg.out}/{LAYOUT_FILE}")


def _num(v) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def probe_note(m: dict) -> str:
    """The DCI probes' mean train/test accuracy beside D: probes that fit the train split but not the test split
    mean too few objects for D (and the position blocks chosen from it) to be stable."""
    train, test = m.get("probe_train_accuracy"), m.get("probe_test_accuracy")
    if train is None or test is None:
        return ""
    warn = "; the probes overfit: raise num_scenes" if train - test > 0.3 else ""
    return f"  (probe accuracy train {train:.2f} / test {test:.2f}{warn})"


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("analyze", job)

if __name__ == "__main__":
    main()

"""``blockrl-pretrain``: train a scene encoder (``encoder=osrt|blockslot|...`` or a user's) on a multi-view dataset.

    blockrl-pretrain encoder=blockslot data=data/franka3d-tiny scale=tiny steps=2000 out=runs/enc
    torchrun --nproc_per_node=2 -m blockrl.cli.pretrain encoder=osrt data=... out=...   # DDP (gloo/NCCL)
    blockrl-pretrain ... resume=true                                                       # exact resume

Data order is a pure function of ``(seed, step, rank)``: scene indices come from a per-epoch permutation and
the loader's view/ray sampling runs under a per-step RNG seed. Together with the saved model, optimizer,
scheduler and RNG states this makes ``resume=true`` continue bit-exactly. ``data=synthetic`` trains on the
analytic scenes of :mod:`blockrl.data.synthetic` (smoke tests, no dataset needed).

The encoder is ``hydra.utils.instantiate(cfg.encoder)`` (``name``, ``checkpoint`` and ``layout`` are blockrl's keys,
not the constructor's), so an encoder class of one's own trains here when its config is found, e.g. through
``hydra.searchpath=[file://DIR]`` with ``DIR/encoder/NAME.yaml``. It needs ``loss(batch) -> dict`` (``loss`` and
any other scalar terms to log), ``encode``, ``render(slots, ray_origins, ray_dirs, chunk=None) -> (rgb,
slot_weights)`` and ``.layout``.

Writes ``out/checkpoint.pt`` (atomic; its ``config`` is the encoder config with its ``_target_``, so
:func:`blockrl.encoders.load_encoder` rebuilds the same class), ``out/pretrain.csv`` (+ wandb offline) and
``out/metrics.json``. A non-finite loss or gradient stops the run with a message; the last good checkpoint stays.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import hydra
import numpy as np
import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from blockrl.encoders.checkpoint import encoder_spec, encoder_state, instantiate_encoder, load_encoder
from blockrl.utils.io import load_checkpoint, prepare_out, save_checkpoint, write_metrics
from blockrl.utils.logging import RunLogger

CHECKPOINT = "checkpoint.pt"


class NonFiniteLossError(RuntimeError):
    """Raised when the loss or the gradient norm is not finite; the last good checkpoint is kept."""


# --- data --------------------------------------------------------------------------------------------------
class StepData:
    """Training and evaluation batches as pure functions of ``(seed, step, rank)``."""

    def __init__(self, cfg: DictConfig, rank: int, world: int) -> None:
        self.cfg, self.rank, self.world = cfg, rank, world
        self.vi, self.rays, self.bs = int(cfg.num_input_views), int(cfg.rays_per_scene), int(cfg.batch_size)
        if str(cfg.data) == "synthetic":
            from blockrl.data.synthetic import SyntheticScenes

            s = cfg.synthetic
            kw = dict(num_views=s.num_views, size=s.size, num_objects=s.num_objects, agent=s.agent)
            self.train = SyntheticScenes(s.num_train, seed=cfg.seed, **kw)
            self.test = SyntheticScenes(s.num_test, seed=cfg.seed + 7919, **kw)
            self.synthetic = True
            self.num_train = len(self.train)
        else:
            from blockrl.data.loader import MultiViewDataset

            extra = OmegaConf.to_container(cfg.loader, resolve=True) if cfg.get("loader") else {}
            self.train = MultiViewDataset(cfg.data, "train", num_input_views=self.vi, num_rays=self.rays, **extra)
            test_extra = {k: v for k, v in extra.items() if k in ("camera_set",)}
            self.test = MultiViewDataset(cfg.data, "test", num_input_views=self.vi, targets_include_inputs=False,
                                         full_view=True, fixed_seed=int(cfg.seed), **test_extra)
            self.synthetic = False
            self.num_train = len(self.train)

    def _seed(self, *parts) -> int:
        h = hashlib.sha256(repr((int(self.cfg.seed),) + parts).encode()).digest()
        return int.from_bytes(h[:8], "little") & ((1 << 62) - 1)

    def scene_indices(self, step: int) -> torch.Tensor:
        n, per = self.num_train, self.bs * self.world
        per_epoch = max(1, n // per)
        epoch, i = divmod(step, per_epoch)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(self._seed("epoch", epoch)))
        if n < per:
            perm = perm.repeat(math.ceil(per / n))
        start = (i * self.world + self.rank) * self.bs
        return perm[start:start + self.bs]

    def train_batch(self, step: int) -> dict:
        idx = self.scene_indices(step)
        g = torch.Generator().manual_seed(self._seed("rays", step, self.rank))
        if self.synthetic:
            return self.train.batch(idx, self.vi, self.rays, g)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._seed("rays", step, self.rank))
            return self.train.__getitems__(idx.tolist())

    def eval_batches(self, num_scenes: int, batch_size: int):
        """Full novel (non-input) views of test scenes: dicts with ``target_*`` covering ``T`` whole views."""
        n = min(num_scenes, len(self.test))
        for start in range(0, n, batch_size):
            idx = torch.arange(start, min(n, start + batch_size))
            if self.synthetic:
                t = self.test
                v_all, hw = t.pixels.shape[1], t.size * t.size
                if v_all <= self.vi:
                    raise ValueError(f"synthetic.num_views={v_all} leaves no novel view for {self.vi} input views")
                from blockrl.data.rays import image_rays

                o, d = image_rays(t.extrinsics[idx, self.vi:], t.intrinsics[idx, self.vi:], t.size, t.size)
                yield {"input_pixels": t.pixels[idx, :self.vi], "input_extrinsics": t.extrinsics[idx, :self.vi],
                       "input_intrinsics": t.intrinsics[idx, :self.vi], "target_origins": o.flatten(1, 2),
                       "target_dirs": d.flatten(1, 2), "target_rgb": t.pixels[idx, self.vi:].flatten(1, 3),
                       "target_seg": t.segmentation[idx, self.vi:].flatten(1, 3)}
            else:
                yield self.test.__getitems__(idx.tolist())


def _to(batch, device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in dict(batch.items()).items()}


# --- optimisation ------------------------------------------------------------------------------------------
def lr_lambda(cfg: DictConfig):
    """Linear warm-up, then ``cosine`` (to ``min_lr_ratio``), ``exp`` (OSRT: ``decay_rate ** (t/decay_steps)``)
    or ``none``."""
    warm, total, kind = int(cfg.optim.warmup_steps), max(1, int(cfg.steps)), str(cfg.optim.decay)
    floor, rate = float(cfg.optim.min_lr_ratio), float(cfg.optim.decay_rate)
    decay_steps = int(cfg.optim.decay_steps or total)
    if kind not in ("cosine", "exp", "none"):
        raise ValueError(f"optim.decay must be one of ['cosine', 'exp', 'none'], got {kind!r}")

    def f(step: int) -> float:
        w = min(1.0, (step + 1) / warm) if warm > 0 else 1.0
        t = max(0, step - warm)
        if kind == "cosine":
            p = min(1.0, t / max(1, total - warm))
            d = floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * p))
        elif kind == "exp":
            d = max(floor, rate ** (t / decay_steps))
        else:
            d = 1.0
        return w * d

    return f


def make_optimizer(cfg: DictConfig, model: torch.nn.Module) -> torch.optim.Optimizer:
    o = cfg.optim
    name = str(o.name).lower()
    kw = dict(lr=float(o.lr), betas=tuple(o.betas), weight_decay=float(o.weight_decay))
    if o.get("fused", True):  # one fused kernel instead of per-op updates: ~3x cheaper on CPU (measured)
        kw["fused"] = True
    if name == "adamw":
        return torch.optim.AdamW(model.parameters(), **kw)
    if name == "adam":
        return torch.optim.Adam(model.parameters(), **kw)
    raise ValueError(f"optim.name must be 'adam' or 'adamw', got {o.name!r}")


def _rng_state() -> dict:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy": {"key": torch.from_numpy(np_state[1].astype(np.int64)),
                                                        "pos": int(np_state[2]), "has_gauss": int(np_state[3]),
                                                        "cached": float(np_state[4])},
             "python": _to_lists(random.getstate())}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _to_lists(x):
    return [_to_lists(v) for v in x] if isinstance(x, (tuple, list)) else x


def _to_tuples(x):
    return tuple(_to_tuples(v) for v in x) if isinstance(x, list) else x


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(("MT19937", n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    random.setstate(_to_tuples(state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def weights_digest(model: torch.nn.Module) -> str:
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().float().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


# --- evaluation --------------------------------------------------------------------------------------------
@torch.no_grad()
def evaluate(model: torch.nn.Module, data: StepData, cfg: DictConfig, device, amp_dtype) -> dict:
    """PSNR on novel views of test scenes, FG-ARI of the mixer weights (background excluded), and what shows when
    objects appear: object-only FG-ARI (background and agent excluded) and the share of object pixels whose
    strongest slot is one of the layout's object slots (for OSRT, whose slots have no roles, the layout's roles
    are nominal)."""
    from blockrl.envs.attributes import AGENT_ID, BACKGROUND_ID, OBJECT_ID_OFFSET
    from blockrl.metrics.ari import fg_ari, mean_ignoring_nan

    was = model.training
    model.eval()
    object_slots = torch.tensor(model.layout.objects, dtype=torch.long)
    mse, aris, obj_aris, owned, obj_pixels = [], [], [], 0, 0
    for batch in data.eval_batches(int(cfg.eval_scenes), int(cfg.batch_size)):
        b = _to(batch, device)
        with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
            slots = model.encode(b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
            rgb, w = model.render(slots, b["target_origins"], b["target_dirs"], chunk=int(cfg.render_chunk))
        mse.append((rgb.float() - b["target_rgb"].float()).pow(2).flatten(1).mean(1).cpu())
        w, seg = w.float().cpu(), b["target_seg"].cpu()
        aris.append(fg_ari(w, seg))
        obj_aris.append(fg_ari(w, seg, ignore_ids=(BACKGROUND_ID, AGENT_ID)))
        on_object = seg.long() >= OBJECT_ID_OFFSET
        owned += int(torch.isin(w.argmax(-1), object_slots)[on_object].sum())
        obj_pixels += int(on_object.sum())
    model.train(was)
    mse = torch.cat(mse)
    return {"eval_psnr": float((-10 * torch.log10(mse.clamp_min(1e-10))).mean()),
            "eval_fg_ari": mean_ignoring_nan(torch.cat(aris)),
            "eval_obj_fg_ari": mean_ignoring_nan(torch.cat(obj_aris)),
            "eval_obj_pixels_in_object_slots": owned / obj_pixels if obj_pixels else float("nan"),
            "eval_scenes": int(mse.numel())}


# --- the run -----------------------------------------------------------------------------------------------
class _LossModule(torch.nn.Module):
    """What DDP wraps: its forward is the model's loss, so gradients are all-reduced during backward."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch):
        return self.model.loss(batch)


def _amp_dtype(cfg: DictConfig, device: torch.device):
    amp = str(cfg.amp).lower()
    if amp not in ("auto", "bf16", "none", "false", "true"):
        raise ValueError(f"amp must be one of ['auto', 'bf16', 'none'], got {cfg.amp!r}")
    if amp in ("none", "false"):
        return None
    if amp in ("bf16", "true"):
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else None
    return torch.bfloat16 if cpu_has_fast_bf16() else None


def cpu_has_fast_bf16() -> bool:
    """AMX / AVX512-BF16 CPUs run bf16 matmuls and convolutions natively (oneDNN)."""
    from blockrl.utils.machine import isa_flags

    return bool({"amx_bf16", "avx512_bf16"} & set(isa_flags()))


def _init_distributed(cfg: DictConfig) -> tuple[int, int]:
    """``(rank, world)`` from torchrun's environment; the process group is started when there are several ranks."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and str(cfg.device) != "cpu" else "gloo"
        dist.init_process_group(backend)
    return rank, world


def _device(cfg: DictConfig, world: int) -> torch.device:
    """``device`` (``auto``: CUDA when there is one; a rank's own GPU under DDP); sets the torch thread count."""
    dev = str(cfg.device)
    if dev == "auto":
        dev = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(dev)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    elif world > 1 and device.type == "cpu":
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    return device


def build_model(cfg: DictConfig) -> tuple[torch.nn.Module, dict]:
    """The encoder to pretrain and the spec its checkpoints store: ``hydra.utils.instantiate`` of ``cfg.encoder``,
    or, with ``encoder.checkpoint=PATH``, that checkpoint's encoder (training continues from its weights)."""
    ckpt = cfg.encoder.get("checkpoint")
    if ckpt:
        model = load_encoder(ckpt)
        return model, model.encoder_spec
    spec = encoder_spec(cfg.encoder)
    return instantiate_encoder(spec), spec


def _any_rank(flag: bool, run: "_Run") -> bool:
    """``flag`` on any rank (all-reduced under DDP, so every rank takes the same branch)."""
    bad = torch.tensor([1.0 if flag else 0.0], device=run.device)
    if run.world > 1:
        dist.all_reduce(bad)
    return bad.item() > 0


def _mask_lambdas(model) -> tuple[float, float] | None:
    """The mask-loss weights of models that have them (SceneModel), which ``mask_start`` holds at 0 early on."""
    if hasattr(model, "lambda_bg") and hasattr(model, "lambda_agent"):
        return model.lambda_bg, model.lambda_agent
    return None


def _same_config(stored, spec: dict, model) -> bool:
    if stored is not None and "_target_" not in stored:  # written before checkpoints kept _target_
        return stored == getattr(model, "config", None)
    return stored == spec


@dataclass
class _Run:
    """What one rank's pretraining run holds."""

    cfg: DictConfig
    rank: int
    world: int
    device: torch.device
    out: Path
    model: torch.nn.Module
    spec: dict
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    data: StepData
    amp_dtype: torch.dtype | None
    start: int = 0
    loss_mod: torch.nn.Module | None = None
    logger: RunLogger | None = None

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def ckpt_path(self) -> Path:
        return self.out / CHECKPOINT


@dataclass
class _Progress:
    """The training loop's running state (what metrics.json reports)."""

    status: str = "finished"
    ran: int = 0
    window: list = field(default_factory=list)  # the last 50 steps' terms
    evals: dict = field(default_factory=dict)
    evaluated_at: int = -1  # step of the last periodic evaluation (the final one is skipped when it would repeat it)


def _setup(cfg: DictConfig) -> _Run:
    rank, world = _init_distributed(cfg)
    device = _device(cfg, world)
    mask_start = int(cfg.get("mask_start") or 0)
    if mask_start < 0:  # checked before out/ is touched
        raise ValueError(f"mask_start must be >= 0 (a step), got {mask_start}")
    out = prepare_out(cfg.out)
    torch.manual_seed(int(cfg.seed))  # same init on every rank (DDP also broadcasts rank 0's weights)
    model, spec = build_model(cfg)
    model = model.to(device)
    if getattr(getattr(model, "encoder", None), "channels_last", False):
        model.encoder.stem.to(memory_format=torch.channels_last)
    opt = make_optimizer(cfg, model)
    run = _Run(cfg, rank, world, device, out, model, spec, opt, torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg)),
               StepData(cfg, rank, world), _amp_dtype(cfg, device))
    run.start = _resume(run)
    loss_mod: torch.nn.Module = _LossModule(model)
    if world > 1:
        loss_mod = torch.nn.parallel.DistributedDataParallel(
            loss_mod, device_ids=[device.index] if device.type == "cuda" else None)
    run.loss_mod = torch.compile(loss_mod) if bool(cfg.compile) else loss_mod
    if run.main:
        run.logger = RunLogger(out, "pretrain", OmegaConf.to_container(cfg, resolve=True), use_wandb=bool(cfg.wandb),
                               resume=run.start > 0)
        if run.start > 0:
            run.logger.truncate(run.start)  # rows after the checkpoint are logged again by this run
    return run


def _resume(run: _Run) -> int:
    """``resume=true``: load model, optimiser, scheduler and RNG states from ``out/checkpoint.pt``; the step."""
    path = run.ckpt_path
    if not bool(run.cfg.resume):
        return 0
    if not path.exists():  # blockrl-pretrain refuses this before any work; a library caller gets the same answer
        raise FileNotFoundError(f"resume=true but {path} does not exist: nothing to resume")
    state = load_checkpoint(path, map_location=run.device)
    if not _same_config(state.get("config"), run.spec, run.model):
        raise ValueError(f"resume: {path} was trained with another encoder config; use a new out= or "
                         f"resume=false.\n checkpoint: {state.get('config')}\n now: {run.spec}")
    run.model.load_state_dict(state["model"])
    run.opt.load_state_dict(state["optimizer"])
    run.sched.load_state_dict(state["scheduler"])
    _set_rng_state(state["rng"][run.rank] if run.rank < len(state["rng"]) else state["rng"][0])
    if run.main:
        print(f"[blockrl-pretrain] resumed from {path} at step {int(state['step'])}")
    return int(state["step"])


def trained_views(data: StepData) -> dict | None:
    """What the encoder sees in training, for the RL env to render the same: ``{"image_size": [H, W]}`` and, from
    a generated dataset, ``camera_set`` and ``cameras`` (the dataset's camera ranges, ``TRAINED_VIEW_KEYS``)."""
    from blockrl.envs.cameras import TRAINED_VIEW_KEYS

    train = data.train
    h, w = (getattr(train, "height", None), getattr(train, "width", None)) if hasattr(train, "height") else \
        (getattr(train, "size", None), getattr(train, "size", None))
    if not (h and w):
        return None
    views = {"image_size": [int(h), int(w)]}
    manifest = Path(str(getattr(train, "root", ""))) / "manifest.json"
    if manifest.is_file():
        dataset = json.loads(manifest.read_text()).get("config", {}).get("dataset", {})
        cameras = {k: dataset[k] for k in TRAINED_VIEW_KEYS if k in dataset}
        if len(cameras) == len(TRAINED_VIEW_KEYS):
            views.update(camera_set=train.camera_set, cameras=cameras)
    return views


def _save(run: _Run, step: int) -> None:
    """Checkpoint (rank 0 writes; every rank's RNG state is kept, so resuming is exact per rank)."""
    rngs = [_rng_state()]
    if run.world > 1:
        gathered = [None] * run.world
        dist.all_gather_object(gathered, rngs[0])
        rngs = gathered
    if run.main:
        save_checkpoint(run.ckpt_path, encoder_state(
            run.model, run.spec, step, optimizer=run.opt.state_dict(), scheduler=run.sched.state_dict(), rng=rngs,
            pretrain_config=OmegaConf.to_container(run.cfg, resolve=True), views=trained_views(run.data)))


def _nonfinite(run: _Run, step: int, loss: torch.Tensor, p: _Progress) -> NonFiniteLossError:
    p.status = "stopped_nonfinite"
    path = run.ckpt_path
    msg = (f"non-finite loss/gradient at step {step} (loss={loss.item()}); training stopped. The last good "
           f"checkpoint {path if path.exists() else '(none written yet)'} is kept; try a lower "
           f"optim.lr, optim.grad_clip>0 or amp=none")
    if run.main:
        write_metrics(run.out, {"status": p.status, "step": step, "message": msg, **p.evals})
    if run.logger:
        run.logger.close()
    return NonFiniteLossError(msg)


def _step(run: _Run, step: int, p: _Progress) -> dict:
    """One optimisation step; its logged terms (with ``lr`` and ``grad_norm``)."""
    batch = _to(run.data.train_batch(step), run.device)
    amp = run.amp_dtype
    with torch.autocast(run.device.type, dtype=amp or torch.float32, enabled=amp is not None):
        terms = run.loss_mod(batch)
    loss = terms["loss"]
    bad = _any_rank(not bool(torch.isfinite(loss.detach())), run)
    if not bad:
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        clip = float(run.cfg.optim.grad_clip or 0)
        gnorm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), clip if clip > 0 else float("inf"))
        bad = _any_rank(not bool(torch.isfinite(gnorm)), run)
    if bad:
        raise _nonfinite(run, step, loss, p)
    run.opt.step()
    run.sched.step()
    last = {k: float(v.detach()) for k, v in terms.items()}
    last.update(lr=run.sched.get_last_lr()[0], grad_norm=float(gnorm))
    return last


def _train(run: _Run) -> _Progress:
    """Steps ``start..steps`` (or to ``stop_at``): logging, periodic evaluations and checkpoints."""
    cfg, p = run.cfg, _Progress()
    steps, mask_start = int(cfg.steps), int(cfg.get("mask_start") or 0)
    lambdas = _mask_lambdas(run.model)
    bar = tqdm(range(run.start, steps), initial=run.start, total=steps, desc="pretrain",
               disable=not run.main or not cfg.progress)
    for step in bar:
        if lambdas is not None:  # mask losses join at mask_start (a function of the step: resuming stays exact)
            run.model.lambda_bg, run.model.lambda_agent = lambdas if step >= mask_start else (0.0, 0.0)
        last = _step(run, step, p)
        p.ran += 1
        p.window = (p.window + [last])[-50:]
        done = step + 1
        if run.main and (done % int(cfg.log_every) == 0 or done == steps):
            run.logger.log(last, done)
            bar.set_postfix(loss=f"{last['loss']:.4f}", psnr=f"{last.get('psnr', float('nan')):.2f}")
        if int(cfg.eval_every) > 0 and (done % int(cfg.eval_every) == 0) and done != steps and run.main:
            p.evals = evaluate(run.model, run.data, cfg, run.device, run.amp_dtype)
            run.logger.log(p.evals, done)
            p.evaluated_at = done
        stop_here = cfg.get("stop_at") is not None and done >= int(cfg.stop_at)
        if (int(cfg.ckpt_every) > 0 and done % int(cfg.ckpt_every) == 0) or done == steps or stop_here:
            _save(run, done)
        if stop_here:
            p.status = "stopped_at"
            break
    if lambdas is not None:
        run.model.lambda_bg, run.model.lambda_agent = lambdas
    return p


def _finish(run: _Run, p: _Progress, wall: float) -> dict:
    """The final evaluation (unless the last step was just evaluated) and ``metrics.json`` (rank 0)."""
    cfg, model = run.cfg, run.model
    digests = [weights_digest(model)]
    if run.world > 1:
        mine, digests = digests[0], [None] * run.world
        dist.all_gather_object(digests, mine)
    metrics: dict = {}
    if run.main:
        end = run.start + p.ran
        if end > 0 and p.evaluated_at != end:  # the step it stopped at (stop_at), not cfg.steps
            p.evals = evaluate(model, run.data, cfg, run.device, run.amp_dtype)
            run.logger.log(p.evals, end)
        mean = {f"train_{k}": float(np.mean([w[k] for w in p.window])) for k in (p.window[0] if p.window else {})}
        metrics = {"status": p.status, "step": end, "encoder": str(cfg.encoder.get("name", "?")),
                   "scale": str(cfg.scale.get("name", "?")), **mean, **p.evals,
                   "steps_per_s": p.ran / wall if wall > 0 else 0.0, "wall_s": wall, "world_size": run.world,
                   "amp": str(run.amp_dtype).replace("torch.", "") if run.amp_dtype else "none",
                   "num_params": sum(q.numel() for q in model.parameters()),
                   "checkpoint": str(run.ckpt_path), "weights_digest_per_rank": digests,
                   "ranks_identical": len(set(digests)) == 1, "layout": model.layout.to_dict()}
        write_metrics(run.out, metrics)
        run.logger.close()
    if run.world > 1:
        dist.barrier()
    return metrics


def run(cfg: DictConfig) -> dict:
    """One pretraining run (see the module doc); the metrics that ``out/metrics.json`` holds (rank 0)."""
    from blockrl.encoders.recipes import apply_dataset_recipe

    apply_dataset_recipe(cfg)  # before anything is built: the dataset's recipe at this scale
    r = _setup(cfg)
    t0 = time.perf_counter()
    progress = _train(r)
    return _finish(r, progress, time.perf_counter() - t0)


def job(cfg: DictConfig) -> None:
    try:
        m = run(cfg)
        if m:  # rank 0
            scores = "  ".join(f"{k} {m[k]:.3f}" for k in ("psnr", "fg_ari", "fg_ari_objects") if k in m)
            print(f"[blockrl-pretrain] {m['status']}: step {m['step']}  {scores} -> {m['checkpoint']}")
    except NonFiniteLossError as e:
        print(f"[blockrl-pretrain] {e}")
        raise SystemExit(1)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("pretrain", job)

if __name__ == "__main__":
    main()

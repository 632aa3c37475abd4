"""``blockrl-pretrain``: train a SceneModel (``encoder=osrt|blockslot|...``) on a multi-view dataset.

    blockrl-pretrain encoder=blockslot data=data/franka3d-tiny scale=tiny steps=2000 out=runs/enc
    torchrun --nproc_per_node=2 -m blockrl.cli.pretrain encoder=osrt data=... out=...   # DDP (gloo/NCCL)
    blockrl-pretrain ... resume=true                                                       # exact resume

Data order is a pure function of ``(seed, step, rank)``: scene indices come from a per-epoch permutation and
the loader's view/ray sampling runs under a per-step RNG seed. Together with the saved model, optimizer,
scheduler and RNG states this makes ``resume=true`` continue bit-exactly. ``data=synthetic`` trains on the
analytic scenes of :mod:`blockrl.encoders.synthetic` (smoke tests, no dataset needed).

Writes ``out/checkpoint.pt`` (atomic; loadable with :func:`blockrl.encoders.load_scene_model`), ``out/pretrain.csv``
(+ wandb offline) and ``out/metrics.json``. A non-finite loss or gradient stops the run with a message; the last
good checkpoint stays.
"""
from __future__ import annotations

import hashlib
import math
import os
import random
import time

import hydra
import numpy as np
import torch
import torch.distributed as dist
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from blockrl.encoders.scene_model import SceneModel, build_scene_model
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
            from blockrl.encoders.synthetic import SyntheticScenes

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
def evaluate(model: SceneModel, data: StepData, cfg: DictConfig, device, amp_dtype) -> dict:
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

    def __init__(self, model: SceneModel) -> None:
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


def run(cfg: DictConfig) -> dict:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() and str(cfg.device) != "cpu" else "gloo"
        dist.init_process_group(backend)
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
    mask_start = int(cfg.get("mask_start") or 0)
    if mask_start < 0:  # checked before out/ is touched
        raise ValueError(f"mask_start must be >= 0 (a step), got {mask_start}")
    out = prepare_out(cfg.out)
    main = rank == 0
    torch.manual_seed(int(cfg.seed))  # same init on every rank (DDP also broadcasts rank 0's weights)
    model = build_scene_model(cfg.encoder).to(device)
    if model.encoder.channels_last:
        model.encoder.stem.to(memory_format=torch.channels_last)
    opt = make_optimizer(cfg, model)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(cfg))
    data = StepData(cfg, rank, world)
    amp_dtype = _amp_dtype(cfg, device)
    ckpt_path = out / CHECKPOINT
    start = 0
    if bool(cfg.resume) and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, map_location=device)
        if state.get("config") != model.config:
            raise ValueError(f"resume: {ckpt_path} was trained with another encoder config; use a new out= or "
                             f"resume=false.\n checkpoint: {state.get('config')}\n now: {model.config}")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        _set_rng_state(state["rng"][rank] if rank < len(state["rng"]) else state["rng"][0])
        start = int(state["step"])
        if main:
            print(f"[blockrl-pretrain] resumed from {ckpt_path} at step {start}")
    elif bool(cfg.resume) and main:
        print(f"[blockrl-pretrain] resume=true but {ckpt_path} does not exist: starting from scratch")
    loss_mod: torch.nn.Module = _LossModule(model)
    if world > 1:
        loss_mod = torch.nn.parallel.DistributedDataParallel(
            loss_mod, device_ids=[device.index] if device.type == "cuda" else None)
    if bool(cfg.compile):
        loss_mod = torch.compile(loss_mod)
    logger = RunLogger(out, "pretrain", OmegaConf.to_container(cfg, resolve=True), use_wandb=bool(cfg.wandb),
                       resume=start > 0) if main else None
    if logger is not None and start > 0:
        logger.truncate(start)  # rows after the checkpoint are logged again by this run

    def save(step: int) -> None:
        rngs = [_rng_state()]
        if world > 1:
            gathered = [None] * world
            dist.all_gather_object(gathered, rngs[0])
            rngs = gathered
        if main:
            save_checkpoint(ckpt_path, {**model.checkpoint_state(step), "optimizer": opt.state_dict(),
                                        "scheduler": sched.state_dict(), "rng": rngs,
                                        "pretrain_config": OmegaConf.to_container(cfg, resolve=True)})

    steps, status, last = int(cfg.steps), "finished", {}
    window: list[dict] = []
    t0, ran = time.perf_counter(), 0
    evals: dict = {}
    evaluated_at = -1  # step of the last periodic evaluation (the final one is skipped when it would repeat it)
    gnorm = torch.zeros(())
    bar = tqdm(range(start, steps), initial=start, total=steps, desc="pretrain", disable=not main or not cfg.progress)
    mask_lambdas = (model.lambda_bg, model.lambda_agent)
    for step in bar:
        # mask losses join at mask_start (a function of the step alone, so resuming stays exact)
        model.lambda_bg, model.lambda_agent = mask_lambdas if step >= mask_start else (0.0, 0.0)
        batch = _to(data.train_batch(step), device)
        with torch.autocast(device.type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
            terms = loss_mod(batch)
        loss = terms["loss"]
        bad = torch.tensor([0.0 if torch.isfinite(loss.detach()) else 1.0], device=device)
        if world > 1:
            dist.all_reduce(bad)
        if bad.item() == 0:
            opt.zero_grad(set_to_none=True)
            loss.backward()
            clip = float(cfg.optim.grad_clip or 0)
            gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), clip if clip > 0 else float("inf"))
            bad = torch.tensor([0.0 if torch.isfinite(gnorm) else 1.0], device=device)
            if world > 1:
                dist.all_reduce(bad)
        if bad.item() > 0:
            status = "stopped_nonfinite"
            msg = (f"non-finite loss/gradient at step {step} (loss={loss.item()}); training stopped. The last good "
                   f"checkpoint {ckpt_path if ckpt_path.exists() else '(none written yet)'} is kept; try a lower "
                   f"optim.lr, optim.grad_clip>0 or amp=none")
            if main:
                write_metrics(out, {"status": status, "step": step, "message": msg, **evals})
            if logger:
                logger.close()
            raise NonFiniteLossError(msg)
        opt.step()
        sched.step()
        ran += 1
        last = {k: float(v.detach()) for k, v in terms.items()}
        last.update(lr=sched.get_last_lr()[0], grad_norm=float(gnorm))
        window.append(last)
        window = window[-50:]
        done = step + 1
        if main and (done % int(cfg.log_every) == 0 or done == steps):
            logger.log(last, done)
            bar.set_postfix(loss=f"{last['loss']:.4f}", psnr=f"{last['psnr']:.2f}")
        if int(cfg.eval_every) > 0 and (done % int(cfg.eval_every) == 0) and done != steps and main:
            evals = evaluate(model, data, cfg, device, amp_dtype)
            logger.log(evals, done)
            evaluated_at = done
        stop_here = cfg.get("stop_at") is not None and done >= int(cfg.stop_at)
        if (int(cfg.ckpt_every) > 0 and done % int(cfg.ckpt_every) == 0) or done == steps or stop_here:
            save(done)
        if stop_here:
            status = "stopped_at"
            break
    model.lambda_bg, model.lambda_agent = mask_lambdas
    wall = time.perf_counter() - t0
    digest = weights_digest(model)
    digests = [digest]
    if world > 1:
        digests = [None] * world
        dist.all_gather_object(digests, digest)
    metrics: dict = {}
    if main:
        if start + ran > 0 and evaluated_at != start + ran:  # the step it stopped at (stop_at), not cfg.steps
            evals = evaluate(model, data, cfg, device, amp_dtype)
            logger.log(evals, start + ran)
        mean = {f"train_{k}": float(np.mean([w[k] for w in window])) for k in (window[0] if window else {})}
        metrics = {"status": status, "step": start + ran, "encoder": str(cfg.encoder.get("name", "?")),
                   "scale": str(cfg.scale.get("name", "?")), **mean, **evals,
                   "steps_per_s": ran / wall if wall > 0 else 0.0, "wall_s": wall, "world_size": world,
                   "amp": str(amp_dtype).replace("torch.", "") if amp_dtype else "none",
                   "num_params": sum(p.numel() for p in model.parameters()),
                   "checkpoint": str(ckpt_path), "weights_digest_per_rank": digests,
                   "ranks_identical": len(set(digests)) == 1, "layout": model.layout.to_dict()}
        write_metrics(out, metrics)
        logger.close()
    if world > 1:
        dist.barrier()
    return metrics


@hydra.main(config_path="../conf", config_name="pretrain", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        run(cfg)
    except NonFiniteLossError as e:
        print(f"[blockrl-pretrain] {e}")
        raise SystemExit(1)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    main()

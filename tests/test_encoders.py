"""SceneModel family: shapes and layouts per config, invariances, block independence, reference equivalences,
checkpoints and clear errors."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

import blockrl
from blockrl.encoders import SceneModel, SlotLayout, build_scene_model, load_scene_model
from masked_block_gru import MaskedDenseBlockGRU  # benchmarks/ (on sys.path via tests/conftest.py)
from blockrl.encoders.block_slot import BlockSlotUpdate, GroupGRU
from blockrl.encoders.decoder import MixtureDecoder, build_decoder, mix_broadcast, mix_einsum
from blockrl.data.synthetic import SyntheticScenes
from blockrl.utils.io import load_checkpoint
from pathlib import Path

CONF = str(Path(blockrl.__file__).parent / "conf")
ENCODERS = ["osrt", "blockslot", "blockslot_vanilla", "blockslot_allblock", "setlatent"]

torch.set_num_threads(1)


def encoder_cfg(name: str, *overrides: str):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("pretrain", overrides=["data=synthetic", "out=/tmp/unused", f"encoder={name}", *overrides]).encoder


@pytest.fixture(scope="module")
def scenes():
    return SyntheticScenes(num_scenes=3, num_views=4, size=16, num_objects=2, seed=0)


def small_model(**kw) -> SceneModel:
    base = dict(num_slots=5, slot_dim=16, slot_update="blockslot", num_blocks=4, num_prototypes=6, slot_iters=2,
                slot_mlp_hidden=32, ray_encoding=dict(origin_octaves=3, origin_start=-1, dir_octaves=3),
                encoder=dict(conv_blocks=[[8, 16]], out_dim=24, depth=1, heads=2, dim_head=8, mlp_dim=32),
                decoder=dict(depth=1, heads=2, dim_head=8, mlp_dim=32, mix_dim=16, render_hidden=32),
                lambda_bg=0.5, lambda_agent=0.5)
    base.update(kw)
    return SceneModel(**base)


@pytest.mark.parametrize("name", ENCODERS)
@pytest.mark.parametrize("agents", [1, 0])
def test_shapes_and_layout_every_config(name, agents, scenes):
    torch.manual_seed(0)
    cfg = encoder_cfg(name, f"encoder.num_agent_slots={agents}", f"encoder.num_slots={5 - (1 - agents)}")
    model = instantiate(cfg)
    assert isinstance(model, SceneModel)
    lay = model.layout
    n = 5 - (1 - agents)
    assert lay.num_slots == n and lay.background == (0,)
    assert lay.agent == ((1,) if agents else ())
    assert lay.objects == tuple(range(1 + agents, n))
    assert lay.num_blocks == (None if model.config["slot_update"] == "vanilla" else cfg.num_blocks)
    b = scenes.batch(torch.tensor([0, 1]), 3, 40)
    for v in (1, 3):  # multi-view and single-view
        slots = model.encode(b["input_pixels"][:, :v], b["input_extrinsics"][:, :v], b["input_intrinsics"][:, :v])
        assert slots.shape == (2, n, cfg.slot_dim) and slots.dtype == torch.float32
    rgb, w = model.render(slots, b["target_origins"], b["target_dirs"])
    assert rgb.shape == (2, 40, 3) and w.shape == (2, 40, n)
    assert torch.all((rgb >= 0) & (rgb <= 1))
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 40))
    out = model.loss(b)
    assert set(out) == {"loss", "recon", "mask_bg", "mask_agent", "psnr"}
    assert all(torch.isfinite(v) for v in out.values())
    out["loss"].backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)


def test_uint8_and_chunked_render_match(scenes):
    torch.manual_seed(0)
    m = small_model().eval()
    b = scenes.batch(torch.tensor([0]), 2, 50)
    u8 = (b["input_pixels"] * 255).round().to(torch.uint8)
    with torch.no_grad():
        s_f = m.encode(u8.float() / 255, b["input_extrinsics"], b["input_intrinsics"])
        s_u = m.encode(u8, b["input_extrinsics"], b["input_intrinsics"])
        torch.testing.assert_close(s_f, s_u)
        full = m.render(s_f, b["target_origins"], b["target_dirs"], chunk=1000)
        parts = m.render(s_f, b["target_origins"], b["target_dirs"], chunk=7)
    torch.testing.assert_close(full[0], parts[0])
    torch.testing.assert_close(full[1], parts[1])


@pytest.mark.parametrize("plane_octaves", [0, 3])
def test_split_stem_equals_fused_and_cache_is_exact(scenes, plane_octaves):
    torch.manual_seed(0)
    ray = dict(origin_octaves=3, origin_start=-1, dir_octaves=3, plane_octaves=plane_octaves)
    m = small_model(ray_encoding=ray).eval()
    assert m.encoder.ray_encoder.out_dim == 36 + 4 * plane_octaves
    b = scenes.batch(torch.tensor([0, 1]), 3, 10)
    args = (b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
    with torch.no_grad():
        split = m.encode(*args)
        assert len(m.encoder._cache) == 1
        cached = m.encode(*args)
        m.encoder.stem_mode = "fused"
        fused = m.encode(*args)
        m.encoder.stem_mode = "split"
        torch.testing.assert_close(split, fused, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(split, cached)
        m.encoder.stem.ray_conv.weight.add_(0.5)  # weights changed: the cached ray part must not be reused
        changed = m.encode(*args)
        m.encoder.clear_cache()
        fresh = m.encode(*args)
    torch.testing.assert_close(changed, fresh)
    assert not torch.allclose(changed, split)
    # with gradients on, nothing is cached and the ray conv gets a gradient
    m.train()
    m.encoder.clear_cache()
    m.encode(*args).sum().backward()
    assert not m.encoder._cache and m.encoder.stem.ray_conv.weight.grad is not None


def test_ray_cache_follows_fused_optimizer_steps(scenes):
    """Evaluating between training steps must see the new weights: CPU fused AdamW updates parameters in place
    without bumping their version counter (the cache once served stale ray parts to pretraining's evaluation)."""
    torch.manual_seed(0)
    m = small_model()
    b = scenes.batch(torch.tensor([0, 1]), 3, 10)
    args = (b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2, fused=True)
    with torch.no_grad():
        before = m.encode(*args)  # fills the cache
    m.encode(*args).pow(2).mean().backward()
    opt.step()
    with torch.no_grad():
        after = m.encode(*args)
        m.encoder.clear_cache()
        fresh = m.encode(*args)
    torch.testing.assert_close(after, fresh)
    assert not torch.allclose(after, before)


def test_osrt_object_slot_permutation_equivariance(scenes):
    torch.manual_seed(0)
    m = small_model(slot_update="vanilla", lambda_bg=0.0, lambda_agent=0.0).eval()
    b = scenes.batch(torch.tensor([0, 1]), 3, 10)
    with torch.no_grad():
        tokens = m.encoder(b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
        init = m.slot_attention.init_slots
        perm = torch.tensor([0, 1, 4, 2, 3])  # permute the object slots only
        base = m.slot_attention(tokens, init)
        permuted = m.slot_attention(tokens, init[perm])
        torch.testing.assert_close(permuted, base[:, perm], atol=1e-5, rtol=1e-5)
        # the decoder's image is invariant to the slot order; its weights permute with the slots
        rgb, w = m.render(base, b["target_origins"], b["target_dirs"])
        rgb_p, w_p = m.render(base[:, perm], b["target_origins"], b["target_dirs"])
    torch.testing.assert_close(rgb, rgb_p, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(w[..., perm], w_p, atol=1e-5, rtol=1e-5)


def test_memory_readout_replace_or_residual():
    """memory_readout=replace: object blocks become the prototype readout (the paper); residual: block + readout.
    Near-uniform prototype attention pulls replaced object slots together; residual ones keep their input."""
    torch.manual_seed(0)
    kw = dict(num_slots=5, slot_dim=16, num_special=2, num_blocks=4, num_prototypes=5, mlp_hidden=32)
    rep, res = BlockSlotUpdate(**kw), BlockSlotUpdate(**kw, memory_readout="residual")
    res.load_state_dict(rep.state_dict())
    z, u = torch.randn(2, 5, 16), torch.randn(2, 5, 16)
    blocks = rep.block_step(z[:, 2:], u[:, 2:])
    readout = rep.memory(blocks)
    torch.testing.assert_close(rep(z, u)[:, 2:], readout.flatten(-2))
    torch.testing.assert_close(res(z, u)[:, 2:], (blocks + readout).flatten(-2))
    torch.testing.assert_close(res(z, u)[:, :2], rep(z, u)[:, :2])  # background/agent slots: unchanged
    spread = lambda x: torch.pdist(x[0, 2:]).mean()  # noqa: E731
    assert spread(rep(z, u)) < 0.5 * spread(res(z, u))
    with pytest.raises(ValueError, match="memory_readout"):
        BlockSlotUpdate(**kw, memory_readout="gated")
    assert small_model(memory_readout="residual").slot_attention.update.memory_readout == "residual"


def test_memory_norm_reads_layer_normed_prototypes():
    """memory_norm: attention of the normed block over per-block layer-normed prototypes, read out as those
    prototypes; sharper than the raw memory, whose readout is near the prototypes' mean."""
    torch.manual_seed(0)
    kw = dict(num_slots=5, slot_dim=16, num_special=1, num_blocks=4, num_prototypes=6, mlp_hidden=32)
    raw, normed = BlockSlotUpdate(**kw), BlockSlotUpdate(**kw, memory_norm=True)
    blocks = torch.randn(2, 4, 4, 4)  # [B, n, M, d]
    mem = normed.memory
    p = F.layer_norm(mem.prototypes, (4,)) * mem.memory_norm.weight[:, None] + mem.memory_norm.bias[:, None]
    q = F.layer_norm(blocks, (4,)) * mem.norm.weight + mem.norm.bias
    attn = torch.softmax(torch.einsum("bnmd,mkd->bnmk", q, p) / 2.0, -1)
    torch.testing.assert_close(mem(blocks), torch.einsum("bnmk,mkd->bnmd", attn, p))
    raw_attn = torch.softmax(torch.einsum("bnmd,mkd->bnmk", raw.memory.norm(blocks), raw.memory.prototypes) / 2.0, -1)
    assert attn.amax(-1).mean() > raw_attn.amax(-1).mean() + 0.1
    assert small_model(memory_norm=True).slot_attention.update.memory.memory_norm is not None


def mask_loss_case(scenes, mask_loss: str):
    """A small model with lambda_bg 0.3 and lambda_agent 0.7: the model, its batch, its ``loss`` output, and its
    render of the batch's target rays (what each mask-loss reference is computed from)."""
    torch.manual_seed(0)
    m = small_model(lambda_bg=0.3, lambda_agent=0.7, mask_loss=mask_loss)
    b = scenes.batch(torch.tensor([0, 1]), 3, 64)
    out = m.loss(b)
    with torch.no_grad():
        slots = m.encode(b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
        rgb, w = m.render(slots, b["target_origins"], b["target_dirs"])
    return m, b, out, rgb, w


def test_mask_loss_bce_is_cross_entropy_of_role_weights(scenes):
    _, b, out, rgb, w = mask_loss_case(scenes, "bce")
    with torch.no_grad():
        seg = b["target_seg"]
        xent = lambda p, y: -(y * p.log() + (1 - y) * (1 - p).log()).mean()  # noqa: E731
        bg, ag = xent(w[..., 0], (seg == 0).float()), xent(w[..., 1], (seg == 1).float())
    torch.testing.assert_close(out["mask_bg"], bg)
    torch.testing.assert_close(out["mask_agent"], ag)
    torch.testing.assert_close(out["loss"], ((rgb - b["target_rgb"]) ** 2).mean() + 0.3 * bg + 0.7 * ag)
    with pytest.raises(ValueError, match="mask_loss"):
        small_model(mask_loss="dice")


def test_mask_loss_balanced_averages_each_class_separately(scenes):
    """balanced: Eq. 4's error averaged over the role's rays and over the other rays, then the two means
    averaged; equal to the paper's plain mean when the two classes are equally many."""
    _, b, out, rgb, w = mask_loss_case(scenes, "balanced")
    with torch.no_grad():
        t, seg = b["target_rgb"], b["target_seg"]
        for name, slot, sid in (("mask_bg", 0, 0), ("mask_agent", 1, 1)):
            gt = seg == sid
            err = ((w[..., slot:slot + 1] * rgb - gt.float()[..., None] * t) ** 2).sum(-1)
            assert gt.any() and (~gt).any()
            torch.testing.assert_close(out[name], 0.5 * (err[gt].mean() + err[~gt].mean()))
    from blockrl.encoders.scene_model import _balanced_mean
    err, half = torch.rand(6), torch.tensor([1, 0, 1, 0, 1, 0], dtype=torch.bool)
    torch.testing.assert_close(_balanced_mean(err, half), err.mean())
    torch.testing.assert_close(_balanced_mean(err, torch.ones(6, dtype=torch.bool)), 0.5 * err.mean())


def test_scale_cpu_block_slot_recipe():
    """scale=cpu: memory_norm and the balanced mask loss from step 2000; other scales keep Eq. 4 from step 0."""
    cpu = encoder_cfg("blockslot", "scale=cpu")
    assert cpu.memory_norm is True and cpu.mask_loss == "balanced"
    assert encoder_cfg("blockslot", "scale=paper").mask_loss == "paper"
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        starts = {sc: compose("pretrain", overrides=["data=synthetic", "out=/tmp/unused", f"scale={sc}"]).mask_start
                  for sc in ("cpu", "small", "paper")}
    assert starts == {"cpu": 2000, "small": 0, "paper": 0}
    assert small_model(mask_loss=cpu.mask_loss, memory_norm=cpu.memory_norm).mask_loss == "balanced"


def test_block_independence():
    torch.manual_seed(0)
    upd = BlockSlotUpdate(num_slots=5, slot_dim=16, num_special=2, num_blocks=4, num_prototypes=5, mlp_hidden=32)
    z, u = torch.randn(2, 3, 16), torch.randn(2, 3, 16)
    base = upd.block_step(z, u)  # [2, 3 object slots, 4 blocks, 4]
    u2 = u.clone()
    u2[1, 2, 4:8] += 1.0  # change block 1 of object slot 2 in scene 1
    diff = (upd.block_step(z, u2) - base).abs().amax(-1)
    assert diff[1, 2, 1] > 1e-3
    diff[1, 2, 1] = 0
    assert diff.max() == 0  # every other block and slot is untouched
    # the concept-memory readout is per block too
    blocks = torch.randn(2, 3, 4, 4)
    blocks2 = blocks.clone()
    blocks2[0, 1, 3] += torch.randn(4)  # (a constant shift would vanish in the LayerNorm)
    rd = (upd.memory(blocks2) - upd.memory(blocks)).abs().amax(-1)
    assert rd[0, 1, 3] > 1e-4
    rd[0, 1, 3] = 0
    assert rd.max() == 0
    # special slots: each has its own GRU + MLP (different weights give different updates for equal inputs)
    s = torch.randn(1, 1, 16).expand(1, 2, 16)
    out = upd.special(s, s)
    assert not torch.allclose(out[0, 0], out[0, 1])
    # and the full update keeps background/agent updates independent of object inputs
    zs, us = torch.randn(1, 5, 16), torch.randn(1, 5, 16)
    us2 = us.clone()
    us2[0, 3] += 1
    d = (upd(zs, us2) - upd(zs, us)).abs().amax(-1)[0]
    assert d[:3].max() == 0 and d[4] == 0 and d[3] > 0


def test_group_gru_matches_grucell_and_masked_dense_gru():
    torch.manual_seed(0)
    gg = GroupGRU(groups=3, in_dim=4, hidden=4)
    x, h = torch.randn(5, 3, 4), torch.randn(5, 3, 4)
    out = gg(x, h)
    for g in range(3):
        cell = torch.nn.GRUCell(4, 4)
        with torch.no_grad():
            cell.weight_ih.copy_(gg.ih.weight[g]), cell.bias_ih.copy_(gg.ih.bias[g])
            cell.weight_hh.copy_(gg.hh.weight[g]), cell.bias_hh.copy_(gg.hh.bias[g])
        torch.testing.assert_close(out[:, g], cell(x[:, g], h[:, g]))
    dense = MaskedDenseBlockGRU.from_group(gg)
    torch.testing.assert_close(dense(x.flatten(1), h.flatten(1)), out.flatten(1), atol=1e-6, rtol=1e-5)


def test_einsum_mixer_equals_broadcast():
    w = torch.softmax(torch.randn(2, 7, 5), -1)
    s = torch.randn(2, 5, 6)
    torch.testing.assert_close(mix_einsum(w, s), mix_broadcast(w, s))


def test_mixture_decoder_matches_per_slot_renders_and_is_slot_equivariant():
    """decoder.kind=mixture: each slot renders the ray from [z_n, code] alone; softmax over alpha composites."""
    torch.manual_seed(0)
    ray = dict(origin_octaves=2, origin_start=-1, dir_octaves=2)
    dec = MixtureDecoder(6, ray_encoding=ray, render_hidden=16, render_layers=2)
    slots, o, d = torch.randn(2, 4, 6), torch.randn(2, 9, 3), torch.nn.functional.normalize(torch.randn(2, 9, 3), dim=-1)
    rgb, w = dec(slots, o, d)
    assert rgb.shape == (2, 9, 3) and w.shape == (2, 9, 4)
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 9))
    # reference: one concatenated MLP per slot, composited by hand
    code = dec.ray_encoder(o, d)
    lin = torch.nn.Linear(6 + code.shape[-1], 16)
    with torch.no_grad():
        lin.weight.copy_(torch.cat([dec.slot_in.weight, dec.ray_in.weight], 1))
        lin.bias.copy_(dec.slot_in.bias)
    outs = [dec.render_mlp[1:](torch.relu(lin(torch.cat([slots[:, n:n + 1].expand(-1, 9, -1), code], -1))))
            for n in range(4)]
    alpha = torch.stack([x[..., 3] for x in outs], -1).softmax(-1)
    ref = sum(alpha[..., n:n + 1] * torch.sigmoid(outs[n][..., :3]) for n in range(4))
    torch.testing.assert_close(w, alpha)
    torch.testing.assert_close(rgb, ref)
    perm = torch.tensor([2, 0, 3, 1])
    rgb_p, w_p = dec(slots[:, perm], o, d)
    torch.testing.assert_close(rgb_p, rgb)
    torch.testing.assert_close(w_p, w[..., perm])


def test_decoder_kind_is_a_config_swap(scenes):
    model = small_model(decoder=dict(kind="mixture", depth=1, heads=2, mix_dim=16, render_hidden=32))
    assert isinstance(model.decoder, MixtureDecoder)
    out = model.loss(scenes.batch(torch.tensor([0, 1]), 2, 32))
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and model.decoder.slot_in.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"unknown decoder kind 'nerf'.*\['mixture', 'slot_mixer'\]"):
        build_decoder(8, kind="nerf")
    assert encoder_cfg("blockslot", "scale=small", "scale.encoder.decoder.kind=mixture").decoder.kind == "mixture"


def test_mask_losses_follow_eq4(scenes):
    m, b, out, rgb, w = mask_loss_case(scenes, "paper")
    with torch.no_grad():
        t, seg = b["target_rgb"], b["target_seg"]
        bg = ((w[..., :1] * rgb - (seg == 0).float()[..., None] * t) ** 2).sum(-1).mean()
        ag = ((w[..., 1:2] * rgb - (seg == 1).float()[..., None] * t) ** 2).sum(-1).mean()
        recon = ((rgb - t) ** 2).mean()
    torch.testing.assert_close(out["mask_bg"], bg)
    torch.testing.assert_close(out["mask_agent"], ag)
    torch.testing.assert_close(out["loss"], recon + 0.3 * bg + 0.7 * ag)
    no_seg = {k: v for k, v in b.items() if k != "target_seg"}
    with pytest.raises(KeyError, match="target_seg"):
        m.loss(no_seg)
    with pytest.raises(KeyError, match="input_pixels"):
        m.loss({k: v for k, v in b.items() if k != "input_pixels"})


def test_checkpoint_roundtrip_and_errors(tmp_path, scenes):
    torch.manual_seed(0)
    m = small_model().eval()
    m.set_layout(m.layout.with_position_blocks([2]))
    path = tmp_path / "enc.pt"
    m.save(path, step=7, analysis={"position_blocks": [2]})
    m2 = load_scene_model(path).eval()
    assert m2.layout == m.layout and m2.layout.position_blocks == (2,)
    assert m2.checkpoint_step == 7 and m2.analysis == {"position_blocks": [2]}
    b = scenes.batch(torch.tensor([0]), 2, 5)
    with torch.no_grad():
        args = (b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
        torch.testing.assert_close(m.encode(*args), m2.encode(*args))
    assert build_scene_model({"checkpoint": str(path)}).config == m.config
    # corrupt file
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"bad\.pt"):  # a ValueError naming the file (blockrl.utils.io)
        load_scene_model(bad)
    # another model's weights under this config
    state = load_checkpoint(path)
    state["config"] = {**state["config"], "slot_dim": 32}
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="does not match"):
        load_scene_model(tmp_path / "mismatch.pt")
    torch.save({"model": {}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match=r"not an encoder checkpoint: it lacks \['config', 'layout'\]"):
        load_scene_model(tmp_path / "other.pt")
    state["config"] = {**state["config"], "_target_": "nowhere.Encoder"}
    torch.save(state, tmp_path / "gone.pt")
    with pytest.raises(ValueError, match="nowhere.Encoder could not be built .*PYTHONPATH"):
        load_scene_model(tmp_path / "gone.pt")


def test_checkpoint_stores_target_and_old_checkpoints_load_as_scene_model(tmp_path, scenes):
    """The stored config keeps ``_target_`` (what loading instantiates); a config without one (checkpoints written
    before) is read as SceneModel arguments."""
    from blockrl.encoders import load_encoder

    torch.manual_seed(0)
    m = small_model().eval()
    m.save(tmp_path / "new.pt", step=2)
    state = load_checkpoint(tmp_path / "new.pt")
    assert state["config"] == {"_target_": "blockrl.encoders.SceneModel", **m.config}
    old = {**state, "config": m.config}  # the format before _target_ was stored
    torch.save(old, tmp_path / "old.pt")
    b = scenes.batch(torch.tensor([0]), 2, 5)
    args = (b["input_pixels"], b["input_extrinsics"], b["input_intrinsics"])
    for name in ("new.pt", "old.pt"):
        loaded = load_encoder(tmp_path / name)
        assert type(loaded) is SceneModel and loaded.checkpoint_step == 2
        assert loaded.encoder_spec["_target_"] == "blockrl.encoders.SceneModel"
        with torch.no_grad():
            torch.testing.assert_close(loaded.eval().encode(*args), m.encode(*args))


def test_bad_config_and_inputs_raise_clearly():
    with pytest.raises(ValueError, match="allowed"):
        build_scene_model({"num_slots": 5, "bogus": 1})
    with pytest.raises(ValueError, match="slot_update must be one of"):
        small_model(slot_update="nope")
    with pytest.raises(ValueError, match="num_blocks"):
        small_model(num_blocks=3)
    with pytest.raises(ValueError, match="object slot"):
        small_model(num_slots=2, num_agent_slots=1)
    m = small_model()
    with pytest.raises(ValueError, match=r"pixels \[B,V,H,W,3\]"):
        m.encode(torch.rand(2, 16, 16, 3), torch.eye(4).expand(2, 4, 4), torch.eye(3).expand(2, 3, 3))
    with pytest.raises(ValueError, match="cam_extrinsics"):
        m.encode(torch.rand(1, 2, 16, 16, 3), torch.eye(4).expand(1, 1, 4, 4), torch.eye(3).expand(1, 2, 3, 3))
    with pytest.raises(ValueError, match="rays"):
        m.render(torch.randn(1, 5, 16), torch.zeros(1, 4, 3), torch.zeros(1, 5, 3))
    with pytest.raises(ValueError):
        SlotLayout(num_slots=3, slot_dim=16, background=(0,), agent=(0,))


def test_setlatent_baseline_has_no_slot_competition():
    from blockrl.encoders.slot_attention import SlotAttention

    torch.manual_seed(0)
    x = torch.randn(2, 30, 12)
    comp = SlotAttention(4, 8, 12, iters=1, competition=True)
    plain = SlotAttention(4, 8, 12, iters=1, competition=False)
    plain.load_state_dict(comp.state_dict())
    _, a_comp = comp(x, return_attn=True)
    _, a_plain = plain(x, return_attn=True)
    torch.testing.assert_close(a_comp.sum(1), torch.ones(2, 30), atol=1e-5, rtol=0)  # slots share each token
    torch.testing.assert_close(a_plain.sum(-1), torch.ones(2, 4))  # each latent averages over tokens
    assert not torch.allclose(a_comp.sum(1), a_plain.sum(1))


def test_gaussian_slot_init_samples_in_training_and_is_deterministic_in_eval():
    from blockrl.encoders.slot_attention import SlotAttention

    torch.manual_seed(0)
    x = torch.randn(2, 30, 12)
    learned = SlotAttention(4, 8, 12, iters=2)
    gauss = SlotAttention(4, 8, 12, iters=2, init_mode="gaussian")
    gauss.load_state_dict({**learned.state_dict(), "init_log_sigma": gauss.init_log_sigma.detach()})
    a, b = gauss(x), gauss(x)
    assert not torch.allclose(a, b)  # training: fresh starts every call
    gauss.eval()
    torch.testing.assert_close(gauss(x), learned(x))  # eval: the learned means, exactly the learned path
    sigma_grad = torch.autograd.grad(gauss.train()(x).square().sum(), gauss.init_log_sigma)[0]
    assert sigma_grad.abs().sum() > 0  # the spread is learned
    with pytest.raises(ValueError, match="init_mode"):
        SlotAttention(4, 8, 12, init_mode="uniform")
    model = small_model(slot_init="gaussian")
    assert model.config["slot_init"] == "gaussian" and model.slot_attention.init_mode == "gaussian"
    assert encoder_cfg("blockslot", "encoder.slot_init=gaussian").slot_init == "gaussian"


def test_build_encoder_instantiates_loads_and_refuses_clearly(tmp_path):
    """blockrl.encoders.build_encoder: the frozen encoder of an RL run."""
    from blockrl.encoders import build_encoder
    from blockrl.encoders.state import StateEncoder

    enc = build_encoder({"_target_": "blockrl.encoders.state.StateEncoder", "name": "state", "checkpoint": None,
                         "layout": None, "num_objects": 2})
    assert type(enc) is StateEncoder and enc.num_objects == 2 and not enc.training
    with pytest.raises(ValueError) as err:
        build_encoder(encoder_cfg("blockslot", "scale=tiny"))
    assert str(err.value) == ("encoder=blockslot is an image encoder: pass encoder.checkpoint=PATH of a "
                              "blockrl-pretrain run, or use encoder=state")
    with pytest.raises(TypeError, match=r"^torch.nn.modules.linear.Linear is not an encoder: it needs a .layout"):
        build_encoder({"_target_": "torch.nn.Linear", "in_features": 2, "out_features": 3})
    torch.manual_seed(0)
    m = small_model()
    m.save(tmp_path / "enc.pt", step=3)
    loaded = build_encoder({"_target_": "blockrl.encoders.build_scene_model", "checkpoint": str(tmp_path / "enc.pt"),
                            "num_slots": 99})  # the checkpoint's config rules, not the other keys
    assert type(loaded) is SceneModel and loaded.layout == m.layout and loaded.checkpoint_step == 3
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), m.state_dict().values()))


def test_build_encoder_applies_an_analysis_layout(tmp_path):
    """encoder.layout=DIR adopts DIR/layout.json (position blocks); missing or misfitting files fail clearly."""
    from blockrl.encoders import build_encoder
    from blockrl.encoders.layout import read_layout_file, write_layout_file

    torch.manual_seed(0)
    m = small_model()
    m.save(tmp_path / "enc.pt")
    analysed = m.layout.with_position_blocks([1, 3])
    write_layout_file(tmp_path / "analysis", analysed, {"position_blocks": [1, 3]})
    assert read_layout_file(tmp_path / "analysis") == (analysed, {"position_blocks": [1, 3]})
    for where in (tmp_path / "analysis", tmp_path / "analysis" / "layout.json"):
        enc = build_encoder({"_target_": "x", "checkpoint": str(tmp_path / "enc.pt"), "layout": str(where)})
        assert enc.layout == analysed and enc.layout.static_blocks == (0, 2)
    with pytest.raises(FileNotFoundError, match=r"layout file .*nowhere/layout.json does not exist"):
        build_encoder({"checkpoint": str(tmp_path / "enc.pt"), "layout": str(tmp_path / "nowhere")})
    other = SlotLayout(num_slots=6, slot_dim=16, background=(0,), agent=(1,), objects=(2, 3, 4, 5), num_blocks=4)
    write_layout_file(tmp_path / "other", other, {})
    with pytest.raises(ValueError, match=r"has 6 slots of size 16, but the encoder \(SceneModel\) has 5 slots of "
                                         r"size 16: it describes another encoder"):
        build_encoder({"checkpoint": str(tmp_path / "enc.pt"), "layout": str(tmp_path / "other")})
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "layout.json").write_text('{"analysis": {}}')
    with pytest.raises(ValueError, match="is not a blockrl-analyze layout"):
        build_encoder({"checkpoint": str(tmp_path / "enc.pt"), "layout": str(tmp_path / "bad")})
    # an encoder without set_layout cannot adopt a different layout
    write_layout_file(tmp_path / "state", SlotLayout(num_slots=4, slot_dim=60, objects=(2, 3), num_blocks=4,
                                                    position_blocks=(1,)), {})
    with pytest.raises(TypeError, match="StateEncoder has no set_layout"):
        build_encoder({"_target_": "blockrl.encoders.state.StateEncoder", "num_objects": 2,
                       "layout": str(tmp_path / "state")})

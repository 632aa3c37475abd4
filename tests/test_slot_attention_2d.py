"""The 2D slot-attention yardstick (benchmarks/slot_attention_2d.py): model contract and a short run's JSON."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

import blockrl  # noqa: F401  (sets MUJOCO_GL before mujoco)
from blockrl.data.generate import generate_dataset

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "slot_attention_2d.py"
_spec = importlib.util.spec_from_file_location("slot_attention_2d", _PATH)
sa2d = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(sa2d)


def test_masks_are_a_partition_and_slot_attention_is_permutation_equivariant():
    torch.manual_seed(0)
    model = sa2d.SlotAutoencoder2D(image_size=16, num_slots=3, slot_dim=16, channels=8).eval()
    x = torch.rand(2, 3, 16, 16)
    recon, masks = model(x)
    assert recon.shape == (2, 3, 16, 16) and masks.shape == (2, 3, 16, 16)
    torch.testing.assert_close(masks.sum(1), torch.ones(2, 16, 16))
    # slot attention is equivariant to permuting the sampled initial slots (no slot has an identity)
    init = model.slot_mu + model.slot_log_sigma.exp() * torch.randn(2, 3, 16)
    perm = torch.tensor([2, 0, 1])
    with torch.no_grad():
        tokens = model.enc_mlp((model.encoder(x).permute(0, 2, 3, 1) + model.enc_pos(model.grid)).flatten(1, 2))
        slots = model.slot_attention(tokens, init=init)
        slots_perm = model.slot_attention(tokens, init=init[:, perm])
    torch.testing.assert_close(slots_perm, slots[:, perm], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="multiple of 4"):
        sa2d.SlotAutoencoder2D(image_size=18, num_slots=3)


def test_short_run_reports_a_curve(tmp_path):
    root = tmp_path / "clevr"
    cfg = dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=4, num_test=2, height=16, width=16,
               num_views=2)
    generate_dataset(cfg, root, seed=0, workers=1, chunk_size=4, progress=False)
    out = tmp_path / "sa.json"
    res = sa2d.main(["--data", str(root), "--num-slots", "4", "--steps", "4", "--eval-every", "2",
                     "--batch-size", "4", "--image-size", "8", "--channels", "8", "--slot-dim", "16",
                     "--out", str(out)])
    assert [r["step"] for r in res["curve"]] == [2, 4]
    assert res["train_views"] == 8 and json.loads(out.read_text())["final"]["step"] == 4
    for row in res["curve"]:
        assert 0.0 < row["psnr"] < 60.0 and -1.0 <= row["obj_fg_ari"] <= 1.0

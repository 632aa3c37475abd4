"""Shared helpers: atomic writes, checkpoints, run logging, slot layout, runtime set-up."""
import csv
import json
import os
import subprocess
import sys

import pytest
import torch

from blockrl.encoders.layout import SlotLayout
from blockrl.utils.errors import CheckpointError, OutputError, UserError
from blockrl.utils.io import (atomic_write_bytes, atomic_write_json, guard_out, load_checkpoint, prepare_out,
                              run_tool, save_checkpoint, write_marker, write_metrics)
from blockrl.utils.logging import RunLogger
from blockrl.utils.machine import cpu_model, isa_flags, machine_info


def test_prepare_out_requires_a_folder(tmp_path):
    with pytest.raises(ValueError, match="out=DIR"):
        prepare_out("???")
    p = prepare_out(tmp_path / "a" / "b")
    assert p.is_dir()


def test_prepare_out_refuses_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        prepare_out(tmp_path / "f")
    assert (tmp_path / "f").read_text() == "x"


def _tree(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_guard_out_resume_overwrite_and_stale_temp_files(tmp_path):
    new = tmp_path / "new"
    assert guard_out(new, "train", resume_file="checkpoint.pt") == (new, False) and not new.exists()
    with pytest.raises(OutputError, match="nothing to resume"):
        guard_out(new, "train", resume=True, resume_file="checkpoint.pt")
    run = tmp_path / "run"
    run.mkdir()
    write_marker(run, "train")
    (run / "checkpoint.pt").write_bytes(b"ckpt")
    (run / ".replay-000000000060.pt.k3j4h5g6.tmp").write_bytes(b"half")
    before = _tree(run)
    with pytest.raises(OutputError, match="holds a started blockrl-train run; pass resume=true"):
        guard_out(run, "train", resume_file="checkpoint.pt")
    with pytest.raises(OutputError, match="holds a blockrl-train run; blockrl-pretrain does not write"):
        guard_out(run, "pretrain", overwrite=True, resume_file="checkpoint.pt")
    assert _tree(run) == before  # refusals change nothing
    guard_out(run, "train", resume=True, resume_file="checkpoint.pt")
    assert sorted(_tree(run)) == [".blockrl-run", "checkpoint.pt"]  # only the stale temp file went
    guard_out(run, "train", overwrite=True, resume_file="checkpoint.pt")
    assert list(run.iterdir()) == []


def test_overwrite_never_destroys_another_tools_run(tmp_path):
    """A run folder may hold other tools' runs (``runs/rl/eval``), and folders written before markers existed name
    their tool only in ``.hydra/hydra.yaml``: neither is emptied by another tool's ``overwrite=true``."""
    run = tmp_path / "rl"
    (run / "eval").mkdir(parents=True)
    write_marker(run, "train")
    (run / "checkpoint.pt").write_bytes(b"ckpt")
    write_marker(run / "eval", "eval")
    (run / "eval" / "metrics.json").write_text("{}")
    (run / "eval" / ".eval.json.a1b2c3d4.tmp").write_bytes(b"being written")
    before = _tree(run)
    with pytest.raises(OutputError, match=r"overwrite=true: out=.* also holds 1 run\(s\) of other tools \(eval\)"):
        guard_out(run, "train", overwrite=True, resume_file="checkpoint.pt")
    guard_out(run, "train", resume=True, resume_file="checkpoint.pt")  # a nested run's temp file is not ours
    assert _tree(run) == before
    old = tmp_path / "old"
    (old / ".hydra").mkdir(parents=True)
    (old / "checkpoint.pt").write_bytes(b"ckpt")
    (old / ".hydra" / "hydra.yaml").write_text("hydra:\n  job:\n    name: train\n    chdir: null\n")
    assert run_tool(old) == "train"
    with pytest.raises(OutputError, match="holds a blockrl-train run; blockrl-report does not write"):
        guard_out(old, "report", overwrite=True)
    (old / ".hydra" / "hydra.yaml").write_text("something else\n")
    with pytest.raises(OutputError, match="overwrite=true: out=.* holds a run of an unknown blockrl tool"):
        guard_out(old, "report", overwrite=True)
    assert (old / "checkpoint.pt").read_bytes() == b"ckpt"


def test_atomic_writes_get_the_umask_permissions(tmp_path):
    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        save_checkpoint(tmp_path / "c.pt", {"step": 1})
    finally:
        os.umask(old)
    assert (tmp_path / "a.bin").stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "c.pt").stat().st_mode & 0o777 == 0o640


def test_atomic_json_leaves_no_temp_files(tmp_path):
    atomic_write_json(tmp_path / "x.json", {"a": torch.tensor([1.0, 2.0]), "b": 3})
    assert json.loads((tmp_path / "x.json").read_text()) == {"a": [1.0, 2.0], "b": 3}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]
    write_metrics(tmp_path, {"psnr": 20.5})
    assert json.loads((tmp_path / "metrics.json").read_text())["psnr"] == 20.5


def test_failed_write_keeps_previous_file(tmp_path):
    atomic_write_json(tmp_path / "x.json", {"ok": 1})
    with pytest.raises(TypeError):
        atomic_write_json(tmp_path / "x.json", {"bad": object()})
    assert json.loads((tmp_path / "x.json").read_text()) == {"ok": 1}
    assert len(list(tmp_path.iterdir())) == 1


def test_checkpoint_round_trip_and_errors(tmp_path):
    state = {"model": {"w": torch.arange(3.0)}, "step": 7, "config": {"a": [1, 2]}}
    save_checkpoint(tmp_path / "c.pt", state)
    back = load_checkpoint(tmp_path / "c.pt")
    assert back["step"] == 7 and torch.equal(back["model"]["w"], torch.arange(3.0))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.pt"):
        load_checkpoint(tmp_path / "bad.pt")


def test_a_file_that_is_not_a_checkpoint_is_one_user_error(tmp_path):
    save_checkpoint(tmp_path / "good.pt", {"w": torch.zeros(1000)})
    good = (tmp_path / "good.pt").read_bytes()
    cases = {"random.pt": os.urandom(4096), "truncated.pt": good[: len(good) // 2],
             "json.pt": json.dumps({"step": 1}).encode(), "empty.pt": b""}
    for name, data in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CheckpointError) as err:
            load_checkpoint(tmp_path / name)
        msg = str(err.value)
        what = "is damaged: its bytes do not match" if name == "truncated.pt" else "is not a blockrl checkpoint ("
        assert msg.startswith(f"{tmp_path / name} {what}") and "\n" not in msg, name
        assert isinstance(err.value, UserError)
    torch.save(torch.zeros(2), tmp_path / "tensor.pt")
    with pytest.raises(CheckpointError, match=r"tensor.pt is not a blockrl checkpoint \(it holds a Tensor"):
        load_checkpoint(tmp_path / "tensor.pt")


def test_run_logger_csv_resume_and_new_columns(tmp_path):
    log = RunLogger(tmp_path, "train", use_wandb=False)
    log.log({"loss": torch.tensor(1.5)}, step=1)
    log.log({"loss": 1.0, "psnr": 12.0}, step=2)
    log.close()
    log = RunLogger(tmp_path, "train", use_wandb=False, resume=True)
    log.log({"loss": 0.5}, step=3)
    rows = list(csv.DictReader(open(tmp_path / "train.csv")))
    assert [r["step"] for r in rows] == ["1", "2", "3"]
    assert rows[0]["psnr"] == "" and rows[1]["psnr"] == "12.0" and float(rows[2]["loss"]) == 0.5


def test_slot_layout_blocks_and_validation():
    lay = SlotLayout(num_slots=5, slot_dim=64, background=(0,), agent=(1,), objects=(2, 3, 4), num_blocks=8,
                     position_blocks=(3,))
    assert lay.block_dim == 8 and lay.static_blocks == (0, 1, 2, 4, 5, 6, 7)
    assert SlotLayout.from_dict(json.loads(json.dumps(lay.to_dict()))) == lay
    assert lay.with_position_blocks([1, 2]).static_blocks == (0, 3, 4, 5, 6, 7)
    with pytest.raises(ValueError, match="divisible"):
        SlotLayout(num_slots=3, slot_dim=10, objects=(2,), num_blocks=3)
    with pytest.raises(ValueError, match="distinct"):
        SlotLayout(num_slots=3, slot_dim=8, objects=(1, 2))
    with pytest.raises(ValueError, match="position_blocks"):
        SlotLayout(num_slots=3, slot_dim=8, objects=(2,), position_blocks=(0,))


def test_import_blockrl_is_light_and_triton_still_comes_before_mujoco():
    code = ("import sys, blockrl, blockrl.config, blockrl.utils.cli, blockrl.utils.io; "
            "print('torch' in sys.modules, 'tensordict' in sys.modules); import mujoco; "
            "print('tensordict' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False", "True"]


def test_import_sets_default_gl_and_keeps_user_choice():
    code = "import os, blockrl, sys; import mujoco; print(os.environ['MUJOCO_GL'], 'triton' in sys.modules or 'torch' in sys.modules)"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["egl", "True"]
    env["MUJOCO_GL"] = "osmesa"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split()[0] == "osmesa"
    env["MUJOCO_GL"] = "vulkan-nope"
    res = subprocess.run([sys.executable, "-c", "import blockrl"], env=env, capture_output=True, text=True)
    assert res.returncode != 0 and "MUJOCO_GL" in res.stderr


def test_run_logger_resume_drops_rows_after_the_checkpoint(tmp_path):
    log = RunLogger(tmp_path, "train", use_wandb=False)
    for step in (10, 20, 30):
        log.log({"loss": step / 10}, step=step)
    log.close()
    resumed = RunLogger(tmp_path, "train", use_wandb=False, resume=True)
    resumed.truncate(20)  # the checkpoint was written at step 20; the crashed run had logged 30 too
    resumed.log({"loss": 3.5, "new_key": 1.0}, step=30)
    rows = list(csv.DictReader(open(tmp_path / "train.csv")))
    assert [r["step"] for r in rows] == ["10", "20", "30"] and rows[-1]["loss"] == "3.5"
    assert rows[0]["new_key"] == "" and rows[-1]["new_key"] == "1.0"


CPUINFO = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_tile amx_bf16 amx_int8
"""


def test_machine_info_reads_the_model_and_the_extensions_that_set_matmul_speed():
    assert cpu_model(CPUINFO) == "Intel(R) Xeon(R) Platinum 8480+"
    assert isa_flags(CPUINFO) == ["avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"]
    assert isa_flags("flags\t: fpu sse2 avx2\n") == ["avx2"] and isa_flags("") == []
    info = machine_info()
    assert info["cpu_count"] == os.cpu_count() and info["torch"] == torch.__version__
    json.dumps(info)  # goes into benchmark JSON and metrics.json as is


def test_library_logs_to_stderr_keeps_stdout_for_the_json():
    """TorchRL's INFO lines must reach stderr, not the stdout a benchmark's JSON is read from."""
    code = ("import logging; from blockrl.utils.logging import library_logs_to_stderr; library_logs_to_stderr(); "
            "logging.getLogger('torchrl').info('storage initialised'); print('{}')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "{}"
    assert "storage initialised" in res.stderr


def test_any_changed_or_truncated_byte_of_a_checkpoint_is_refused_never_loaded(tmp_path):
    """Property-style: seeded random bit flips anywhere in the file and truncations at random lengths; each is one
    CheckpointError line naming the file, and the good file still loads."""
    import random

    import torch

    from blockrl.utils.errors import CheckpointError
    from blockrl.utils.io import load_checkpoint, save_checkpoint

    good_path = tmp_path / "checkpoint.pt"
    save_checkpoint(good_path, {"w": torch.randn(300), "state": {"frames": 7, "names": ["a", "b"]}})
    good = good_path.read_bytes()
    rng = random.Random(0)
    bad = tmp_path / "bad.pt"
    cases = [bytes(b ^ (1 << rng.randrange(8)) if i == off else b for i, b in enumerate(good))
             for off in (rng.randrange(len(good)) for _ in range(40))]
    cases += [good[: rng.randrange(len(good))] for _ in range(10)]
    for data in cases:
        bad.write_bytes(data)
        with pytest.raises(CheckpointError) as err:
            load_checkpoint(bad)
        assert str(bad) in str(err.value) and "\n" not in str(err.value)
    assert load_checkpoint(good_path)["state"]["frames"] == 7 and good_path.read_bytes() == good

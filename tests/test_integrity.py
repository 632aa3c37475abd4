"""Nothing lost, nothing silent: datasets open read-only, damage is refused in one line, generate repairs it exactly."""
from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import blockrl  # noqa: F401  (sets MUJOCO_GL before mujoco)
from blockrl.data import DatasetError
from blockrl.data import generate as gen_mod
from blockrl.data.generate import generate_dataset
from blockrl.data.loader import MultiViewDataset
from blockrl.data.storage import DatasetWarning, load_dataset, tensor_checksum

CFG = dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=6, num_test=3, height=16, width=16,
           num_views=2)
CHUNK = 2
SEED = 5
ROW = 2 * 16 * 16 * 3  # bytes of one scene of pixels


def _generate(root, **kw) -> dict:
    return generate_dataset(CFG, root, seed=SEED, chunk_size=CHUNK, progress=False, **kw)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = tmp_path_factory.mktemp("clean")
    _generate(root)
    return root


@pytest.fixture
def ds(clean, tmp_path):
    return Path(shutil.copytree(clean, tmp_path / "ds"))


def _files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*") if p.is_file())


def _snapshot(root: Path) -> dict[str, tuple[bytes, int]]:
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) for p in _files(root)}


def _contents(root: Path) -> dict[str, bytes]:
    return {k: v[0] for k, v in _snapshot(root).items() if k.endswith((".memmap", ".json")) and "metrics" not in k}


def _flip(path: Path, offset: int) -> int:
    with open(path, "r+b") as f:
        f.seek(offset)
        old = f.read(1)[0]
        f.seek(offset)
        f.write(bytes([old ^ 0x5A]))
    return old


def _refusal(root, part="train", **kw) -> str:
    with pytest.raises(DatasetError) as e:
        load_dataset(root, part, **kw)
    msg = str(e.value)
    assert "\n" not in msg and isinstance(e.value, ValueError)
    return msg


def _row_bytes(path: Path, part: str) -> int:
    return path.stat().st_size // CFG[f"num_{part}"]


# --- refusal ----------------------------------------------------------------------------------------------------
def test_truncated_file_is_refused_in_one_line_and_left_as_it_is(ds):
    path = ds / "train" / "pixels.memmap"
    full = path.stat().st_size
    assert full == 6 * ROW
    with open(path, "r+b") as f:
        f.truncate(2600)  # the case: a third of the file is left
    before = _snapshot(ds)
    want = (f"{path} has 2,600 bytes but its 6 scenes of [2, 16, 16, 3] x 1-byte items need {full:,} (truncated); "
            f"rerun the blockrl-generate command that made it (out={ds}) to repair it")
    assert _refusal(ds) == want
    assert _refusal(ds, verify=False) == want  # sizes are checked at every open
    with pytest.raises(DatasetError, match="truncated"):
        MultiViewDataset(ds, "train", num_input_views=1, num_rays=8)
    assert path.stat().st_size == 2600  # no zero-padding
    assert _snapshot(ds) == before
    load_dataset(ds, "test")  # the other part is intact


def test_a_flipped_byte_in_any_data_file_is_refused(ds):
    rng = np.random.default_rng(20240611)
    files = sorted(ds.glob("*/*.memmap"))
    assert len(files) == 12
    for _ in range(10):
        path = files[rng.integers(len(files))]
        part = path.parent.name
        offset = int(rng.integers(path.stat().st_size))
        old = _flip(path, offset)
        scene = offset // _row_bytes(path, part)
        chunk = scene // CHUNK
        start, end = chunk * CHUNK, min((chunk + 1) * CHUNK, CFG[f"num_{part}"])
        msg = _refusal(ds, part)
        assert msg.startswith(f"{path}: scenes {start}-{end - 1} (chunk {chunk}) fails its crc32 checksum"), msg
        assert msg.endswith(f"rerun the blockrl-generate command that made it (out={ds}) to repair it")
        with open(path, "r+b") as f:
            f.seek(offset)
            f.write(bytes([old]))
        load_dataset(ds, part)  # restored: accepted again


def test_verified_files_are_rechecked_once_they_change(ds):
    """Reopening an unchanged, verified dataset is free; any write to a file (new mtime) brings the check back."""
    past = time.time() - 3600
    for p in _files(ds):
        os.utime(p, (past, past))
    load_dataset(ds, "train")
    _flip(ds / "train" / "segmentation.memmap", 5)
    assert "segmentation.memmap: scenes 0-1 (chunk 0) fails" in _refusal(ds)


def test_opening_never_modifies_any_file(ds):
    before = _snapshot(ds)
    for part in ("train", "test"):
        for kw in ({}, {"verify": False}, {"allow_partial": True}):
            td = load_dataset(ds, part, **kw)
            td["pixels"][0] += 1  # the mapping is private: this stays in memory
            td["object_pos"].zero_()
    dataset = MultiViewDataset(ds, "train", num_input_views=1, num_rays=8)
    dataset.__getitems__([0, 3])
    assert load_dataset(ds, "train")["pixels"].sum() > 0
    assert _snapshot(ds) == before


def test_partial_datasets_check_their_committed_prefix(clean, tmp_path):
    root = tmp_path / "partial"
    m = _generate(root, max_scenes=3)  # chunk 1 is half committed: its checksum covers scene 2 alone
    assert m["committed"] == {"train": 3, "test": 0} and not m["complete"]
    assert load_dataset(root, allow_partial=True).batch_size == torch.Size([3])
    _flip(root / "train" / "object_pos.memmap", 2 * 36 + 7)  # scene 2: 3 objects x 3 float32 = 36 bytes a scene
    assert "object_pos.memmap: scenes 2-2 (chunk 1) fails" in _refusal(root, allow_partial=True)
    m = _generate(root)
    assert m["repaired_chunks"] == [{"part": "train", "chunk": 1, "scenes": [2, 3], "keys": ["object_pos"]}]
    assert m["complete"] and _contents(root) == _contents(clean)


# --- repair -------------------------------------------------------------------------------------------------------
def _rendered(monkeypatch) -> list[tuple[str, int]]:
    calls = []
    original = gen_mod.sample_scene

    def spy(generator, seed, part, index):
        calls.append((part, index))
        return original(generator, seed, part, index)

    monkeypatch.setattr(gen_mod, "sample_scene", spy)
    return calls


def test_generate_repairs_exactly_the_damaged_chunk(clean, ds, monkeypatch):
    from blockrl.cli.generate import summary

    _flip(ds / "train" / "pixels.memmap", 2 * ROW + 17)  # scene 2: chunk 1
    _flip(ds / "test" / "cam_intrinsics.memmap", 2 * 72 + 3)  # test scene 2: chunk 1 (2 views x 9 float32)
    healthy = {k: v for k, v in _snapshot(ds).items() if "pixels" not in k and "cam_intrinsics" not in k}
    rendered = _rendered(monkeypatch)
    m = _generate(ds)
    assert rendered == [("train", 2), ("train", 3), ("test", 2)]
    assert m["repaired_chunks"] == [
        {"part": "train", "chunk": 1, "scenes": [2, 4], "keys": ["pixels"]},
        {"part": "test", "chunk": 1, "scenes": [2, 3], "keys": ["cam_intrinsics"]},
    ]
    assert m["complete"] and m["generated_this_run"] == 3 and m["unrepaired_chunks"] == []
    assert _contents(ds) == _contents(clean)  # byte-identical to a clean generation, manifest included
    after = _snapshot(ds)
    assert all(after[k] == v for k, v in healthy.items())  # not even rewritten
    assert "repaired 2 damaged chunk(s): train scenes 2-3 (pixels), test scenes 2-2 (cam_intrinsics)" in summary(m)
    again = _generate(ds)
    assert again["generated_this_run"] == 0 and again["repaired_chunks"] == []


def test_generate_repairs_a_truncated_file(clean, ds):
    path = ds / "train" / "pixels.memmap"
    with open(path, "r+b") as f:
        f.truncate(3 * ROW + 100)  # scenes 0-2 intact, 3 cut, 4-5 gone
    m = _generate(ds, max_scenes=2)  # a time slice: one of the two damaged chunks
    assert m["resized_files"] == [[str(path), 3 * ROW + 100]] and not m["complete"]
    assert m["unrepaired_chunks"] == [{"part": "train", "chunk": 2, "scenes": [4, 6], "keys": ["pixels"]}]
    assert "scenes 4-5 (chunk 2) fails" in _refusal(ds)
    m = _generate(ds)
    assert m["repaired_chunks"] == [{"part": "train", "chunk": 2, "scenes": [4, 6], "keys": ["pixels"]}]
    assert m["complete"] and _contents(ds) == _contents(clean)


def test_a_repair_that_does_not_reproduce_its_checksum_writes_nothing(ds):
    manifest = json.loads((ds / "manifest.json").read_text())
    manifest["chunk_checksums"]["train"]["segmentation"][0] = "00000000"  # as if another renderer had made it
    (ds / "manifest.json").write_text(json.dumps(manifest))
    before = _snapshot(ds)
    with pytest.raises(DatasetError, match=r"segmentation\.memmap: regenerated scenes 0-1 give crc32 \w+ but chunk 0 "
                                           r"recorded 00000000.*overwrite=true") as e:
        _generate(ds)
    assert "\n" not in str(e.value)
    assert {k: v for k, v in _snapshot(ds).items() if k != ".generate.lock"} == before


# --- datasets made before per-chunk checksums ---------------------------------------------------------------------
def _make_legacy(root: Path) -> None:
    """Strip the per-chunk records, keeping the whole-key sha256 that older versions wrote."""
    manifest = json.loads((root / "manifest.json").read_text())
    for field in ("chunk_size", "checksum_algorithm", "chunk_checksums"):
        manifest.pop(field)
    manifest["checksums"] = {p: {k: tensor_checksum(v) for k, v in load_dataset(root, p).items()}
                             for p in ("train", "test")}
    (root / "manifest.json").write_text(json.dumps(manifest))
    (root / "progress.json").write_text(json.dumps({"train": 6, "test": 3}))


def test_older_datasets_open_with_size_checks_and_say_once_how_to_add_checksums(clean, ds):
    _make_legacy(ds)
    with pytest.warns(DatasetWarning, match=rf"{ds} has no per-chunk checksums.*rerun the blockrl-generate command "
                                            rf"that made it \(out={ds}\) to add them"):
        load_dataset(ds, "train")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_dataset(ds, "test")  # said once
    with open(ds / "test" / "pixels.memmap", "r+b") as f:
        f.truncate(10)
    assert "test/pixels.memmap has 10 bytes" in _refusal(ds, "test", verify=False)
    shutil.copyfile(clean / "test" / "pixels.memmap", ds / "test" / "pixels.memmap")
    m = _generate(ds)
    assert m["checksums_added"] and m["repaired_chunks"] == [] and m["generated_this_run"] == 0
    manifest = json.loads((ds / "manifest.json").read_text())
    assert manifest["chunk_checksums"] == json.loads((clean / "manifest.json").read_text())["chunk_checksums"]
    load_dataset(ds, "train")


def test_older_damaged_datasets_regenerate_the_part_their_sha256_rejects(clean, ds):
    _make_legacy(ds)
    _flip(ds / "test" / "segmentation.memmap", 40)
    with pytest.warns(DatasetWarning, match="no per-chunk checksums"):
        assert "test/segmentation.memmap fails its sha256 checksum" in _refusal(ds, "test")
    m = _generate(ds)
    assert [(c["part"], c["scenes"]) for c in m["repaired_chunks"]] == [("test", [0, 2]), ("test", [2, 3])]
    data = {k: v for k, v in _contents(ds).items() if k.endswith(".memmap")}
    assert data == {k: v for k, v in _contents(clean).items() if k.endswith(".memmap")}
    load_dataset(ds, "test")


def test_a_lost_checksum_record_is_refused_and_regenerated(clean, ds):
    manifest = json.loads((ds / "manifest.json").read_text())
    del manifest["chunk_checksums"]
    (ds / "manifest.json").write_text(json.dumps(manifest))
    assert _refusal(ds).startswith(f"{ds / 'manifest.json'}: chunk_checksums missing or malformed")
    m = _generate(ds)
    assert [(c["part"], c["chunk"]) for c in m["repaired_chunks"]] == [("train", 0), ("train", 1), ("train", 2),
                                                                         ("test", 0), ("test", 1)]
    assert _contents(ds) == _contents(clean)

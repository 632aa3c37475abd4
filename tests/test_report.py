"""blockrl-report gathers runs into one report and refuses unfinished runs."""
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from blockrl.cli.report import build_report


def _fake_run(path, metrics, png=True, table=True):
    path.mkdir(parents=True)
    (path / "metrics.json").write_text(json.dumps(metrics))
    (path / ".hydra").mkdir()
    (path / ".hydra" / "config.yaml").write_text("encoder:\n  name: blockslot\nscale:\n  name: tiny\n")
    if png:
        (path / "figs").mkdir()
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(path / "figs" / "curve.png")
    if table:
        (path / "results.md").write_text("| a | b |\n| --- | --- |\n| 1 | 2 |\n")


def test_report_combines_metrics_tables_and_figures(tmp_path):
    enc = {"psnr": 21.25, "dci": {"D": 0.5, "importance": [[0.1, 0.2], [0.3, 0.4]]}}
    _fake_run(tmp_path / "a" / "enc", enc, table=False)
    _fake_run(tmp_path / "b" / "enc", {"success": 0.75, "summary": {"ID": {"success": 0.75}}}, png=False)
    combined = build_report([tmp_path / "a" / "enc", tmp_path / "b" / "enc"], tmp_path / "report")
    assert combined == {"a/enc": enc, "b/enc": {"success": 0.75, "summary": {"ID": {"success": 0.75}}}}
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## a/enc" in md and "## b/enc" in md
    assert "| psnr | 21.25 |" in md and "| dci.D | 0.5 |" in md and "encoder=blockslot" in md
    assert "importance" not in md  # matrices stay in metrics.json
    assert "| success | 0.75 |" in md and "summary.ID" not in md  # the run's own table presents nested results
    assert "| 1 | 2 |" in md
    assert (tmp_path / "report" / "figures" / "a/enc" / "figs" / "curve.png").is_file()
    assert json.loads((tmp_path / "report" / "metrics.json").read_text())["b/enc"]["success"] == 0.75


def test_report_names_the_unfinished_run(tmp_path):
    (tmp_path / "half").mkdir()
    with pytest.raises(FileNotFoundError, match="half has no metrics.json"):
        build_report([tmp_path / "half"], tmp_path / "report")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        build_report([tmp_path / "nope"], tmp_path / "report")


def test_report_cli(tmp_path):
    _fake_run(tmp_path / "rl", {"success": 1.0})
    res = subprocess.run([sys.executable, "-m", "blockrl.cli.report", f"runs=[{tmp_path / 'rl'}]",
                          f"out={tmp_path / 'rep'}"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "rep" / "report.md").is_file()
    res = subprocess.run([sys.executable, "-m", "blockrl.cli.report", f"runs=[{tmp_path / 'rl'}]"],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "out" in res.stderr

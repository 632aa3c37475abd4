"""benchmarks/encoder_throughput.py's arithmetic floor and public-OSRT comparison (no timing is asserted)."""
import pytest
import torch

import encoder_throughput as et  # benchmarks/ (on sys.path via tests/conftest.py)
from public_osrt import import_osrt


def test_the_floor_counts_a_step_s_forward_and_backward_flops():
    x, w = torch.randn(500, 400), torch.randn(400, 300, requires_grad=True)

    def step():  # forward 2mkn, backward the weight gradient only: 2mkn
        (x @ w).sum().backward()

    out = et.arithmetic_floor({"ours": step, "public_osrt": step})
    assert out["reference_gflop_per_step"] == round(4 * 500 * 400 * 300 / 1e9, 1)
    assert out["matmul_peak_gflops"] > 0
    assert out["reference_floor_ms"] == pytest.approx(1000 * 0.24 / out["matmul_peak_gflops"], abs=0.1)
    assert out["public_osrt_floor_ms"] == out["reference_floor_ms"]


def test_public_comparison_prefers_the_step_timed_in_the_same_run():
    ref = {"reference_step_ms": 900.0, "reference_step_cpu_ms": 800.0, "reference_floor_ms": 500.0,
           "public_osrt_step_cpu_ms": 1200.0}
    out = et.public_comparison(ref, public_ms=5000.0)
    assert out["ratio_vs_public_osrt"] == round(800 / 1200, 3) and out["public_osrt_source"].startswith("timed")
    assert out["meets_half_of_public_osrt"] is False and out["half_public_osrt_vs_floor"] == 1.2
    given = et.public_comparison({"reference_step_ms": 900.0}, public_ms=2000.0)
    assert given["ratio_vs_public_osrt"] == 0.45 and given["meets_half_of_public_osrt"] is True
    assert et.public_comparison({"reference_step_ms": 900.0}, public_ms=None) == {}


def test_a_folder_that_is_not_the_public_checkout_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="not a checkout of github.com/stelzner/osrt"):
        import_osrt(tmp_path)

"""Shared test set-up: ``benchmarks/`` on ``sys.path``, so that tests import the benchmark helpers they check
(``policy_bench``, ``masked_block_gru``) the way the benchmark scripts beside them do."""
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
if str(BENCHMARKS) not in sys.path:
    sys.path.insert(0, str(BENCHMARKS))

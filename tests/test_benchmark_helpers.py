"""The benchmarks' shared helpers (benchmarks/_machine.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _machine import shown  # noqa: E402


def test_shown_never_prints_a_targets_limit_for_a_value_beside_it():
    assert shown(5.99, 1, 6.0) == "5.99"  # not "6.0x ... missed"
    assert shown(0.2996, 3, 0.3) == "0.2996"
    assert shown(0.9496, 1, 0.95, scale=100) == "94.96"
    assert shown(0.95, 1, 0.95, scale=100) == "95.0"  # exactly the limit: shown as it is
    assert shown(0.049, 3, 0.046) == "0.049" and shown(12.34, 1) == "12.3"
    assert shown(0.28999, 1, 0.29, scale=100) == "28.999"  # 0.29 * 100 is 28.999999999999996 in floats

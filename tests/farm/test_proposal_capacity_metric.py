"""The infill utilisation that benchmarks/proposal_capacity.py reports, on hand-built rows."""

from __future__ import annotations

import pytest

from tests.benchmark_scripts import load_benchmark

cap = load_benchmark("proposal_capacity")


def rows_of(runs: int, infill_starts: list[float], gap: float, n: int, wall: float = 1.0):
    """``runs`` runs, each ``n`` infill evaluations of ``wall`` s back to back with ``gap`` s
    between (the proposal wait), starting at its entry of ``infill_starts``; plus one initial
    and one final evaluation around them."""
    rows = []
    for r in range(runs):
        t = infill_starts[r]
        rows.append((f"r{r}", "initial", t - gap, wall))
        for _ in range(n):
            t += gap + wall
            rows.append((f"r{r}", "infill", t, wall))
        rows.append((f"r{r}", "final", t + gap + wall, wall))
    return rows


def test_all_slots_busy_but_for_the_proposal_gaps():
    # 4 runs on 4 slots, 1-s evaluations, 0.25 s waiting for each proposal: 80 % busy
    util, window, rate = cap.infill_utilisation(rows_of(4, [0.0] * 4, 0.25, 20), slots=4, sleep_s=1.0)
    assert util == pytest.approx(0.8, abs=0.02)
    assert window == pytest.approx(20 * 1.25 - 0.25, abs=1e-9)
    assert rate == pytest.approx(80 / window, rel=0.02)


def test_half_the_slots_idle_and_staggered_runs():
    # 2 runs on 4 slots; run 1 enters infill 3 s later: the window is where both are in infill
    util, window, _ = cap.infill_utilisation(rows_of(2, [0.0, 3.0], 0.0, 20), slots=4, sleep_s=1.0)
    assert util == pytest.approx(0.5, abs=1e-9)
    assert window == pytest.approx(17.0, abs=1e-9)


def test_no_infill_is_a_clear_error():
    with pytest.raises(ValueError, match="no infill evaluations"):
        cap.infill_utilisation([("r0", "initial", 1.0, 1.0)], slots=1, sleep_s=1.0)

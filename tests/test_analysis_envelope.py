"""The operating envelope: lifted stability over targets, MPC rates and latencies."""

from __future__ import annotations

import pytest

from capsule_cosim.harness.analysis.envelope import (
    RATE_WEIGHT_PROBE,
    envelope_cell,
    envelope_summary,
    operating_envelope,
)


def test_a_rate_weight_destabilises_the_loop_at_10_deg_and_6_hz() -> None:
    row = envelope_cell(("mpc_cam30", 10.0, 6.0, 0.0))
    assert row["stable"] is True and row["stable_rate_weight"] is False
    assert float(row["rho_per_sample"]) < 1.0 < float(row["rho_per_sample_rate_weight"])  # type: ignore[arg-type]


def test_envelope_cells_are_in_grid_order() -> None:
    rows = operating_envelope(("mpc_cam30",), (30.0,), (8.0, 10.0), (0.0, 0.033))
    assert [(r["mpc_hz"], r["camera_latency_s"]) for r in rows] == [
        (8.0, 0.0),
        (8.0, 0.033),
        (10.0, 0.0),
        (10.0, 0.033),
    ]
    # at 30 deg the loop decays at about the pitch mode's passive rate (0.995 per 0.1 s)
    assert all(0.99 < float(r["rho_per_sample"]) < 1.0 for r in rows)  # type: ignore[arg-type]


def test_envelope_summary_counts_the_unstable_cells() -> None:
    rows = [
        {
            "stable": True,
            "rho_per_sample": 0.99,
            "stable_rate_weight": False,
            "rho_per_sample_rate_weight": 1.02,
        },
        {
            "stable": False,
            "rho_per_sample": 1.001,
            "stable_rate_weight": False,
            "rho_per_sample_rate_weight": 1.05,
        },
    ]
    text = envelope_summary(rows)
    assert text == (
        f"envelope: 1/2 cells unstable (largest rho per period 1.0010); with Q_omega "
        f"{RATE_WEIGHT_PROBE:g}: 2/2 (1.0500)"
    )


@pytest.mark.slow
@pytest.mark.long
def test_no_cell_of_the_envelope_is_unstable_with_the_design() -> None:
    rows = operating_envelope(jobs=2)
    assert len(rows) == 3 * 9 * 5 * 4
    assert all(r["stable"] for r in rows), [r for r in rows if not r["stable"]]

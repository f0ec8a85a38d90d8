"""The operating envelope of the sampled loop: its lifted stability over targets, MPC
rates and camera latencies (``envelope.csv`` of ``capsule-cosim analyze``).

The paper's loop runs at 6-10 Hz (QP 100-150 ms), its camera frames arrive up to a frame
late, and the pitch mode at the target moves from 2.4 Hz (10 deg) to 6.6 Hz (40 deg).
Each cell is the exact lifted loop of :func:`lifted_loop` for one paper case retargeted
(:func:`loop_case.paper_case` with ``theta_ref``), at one fixed MPC rate and one camera
latency. Every cell is also computed with a pitch-rate weight ``Q_omega`` of
:data:`RATE_WEIGHT_PROBE` per 0.1 s, the design choice the envelope tests: the rate weight
asks the controller to damp a mode whose phase it cannot know.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from capsule_cosim.harness.analysis.cells import map_cells
from capsule_cosim.harness.analysis.lifted_loop import lifted_loop
from capsule_cosim.harness.analysis.loop_case import paper_case

ENVELOPE_STRATEGIES = ("mpc_cam30", "mpc_cam5", "mpc_ekf_cam1")
ENVELOPE_TARGETS_DEG = (10.0, 12.5, 15.0, 17.5, 20.0, 25.0, 30.0, 35.0, 40.0)
ENVELOPE_MPC_RATES_HZ = (6.0, 7.0, 8.0, 9.0, 10.0)
ENVELOPE_LATENCIES_S = (0.0, 0.033, 0.066, 0.1)
"""Camera latencies: none, one, two and three 30 fps frames, s."""
RATE_WEIGHT_PROBE = 0.1
"""Pitch-rate weight Q_omega per 0.1 s compared with the design's, s2/rad2."""


def envelope_cell(args: tuple[str, float, float, float]) -> dict[str, object]:
    """One row: the lifted spectral radius per MPC period, with the design's weights and
    with ``Q_omega`` = :data:`RATE_WEIGHT_PROBE`."""
    strategy, target_deg, rate_hz, latency_s = args
    case = paper_case(strategy, theta_ref=math.radians(target_deg))
    case = replace(
        case,
        mpc=replace(case.mpc, rate_hz=rate_hz),
        camera=replace(case.camera, latency_s=latency_s),
    )
    probe = replace(case, mpc=replace(case.mpc, Q_omega=RATE_WEIGHT_PROBE))
    rho = lifted_loop(case).spectral_radius_per_sample
    rho_probe = lifted_loop(probe).spectral_radius_per_sample
    return {
        "strategy": strategy,
        "theta_ref_deg": target_deg,
        "mpc_hz": rate_hz,
        "camera_latency_s": latency_s,
        "rho_per_sample": round(rho, 6),
        "stable": rho < 1.0,
        "rho_per_sample_rate_weight": round(rho_probe, 6),
        "stable_rate_weight": rho_probe < 1.0,
    }


def operating_envelope(
    strategies: Sequence[str] = ENVELOPE_STRATEGIES,
    targets_deg: Sequence[float] = ENVELOPE_TARGETS_DEG,
    mpc_rates_hz: Sequence[float] = ENVELOPE_MPC_RATES_HZ,
    latencies_s: Sequence[float] = ENVELOPE_LATENCIES_S,
    jobs: int = 1,
) -> list[dict[str, object]]:
    """Every cell of strategies x targets (deg) x MPC rates (Hz) x camera latencies (s),
    in that order; ``jobs`` > 1 computes them in that many processes."""
    cells = [
        (s, t, r, lat)
        for s in strategies
        for t in targets_deg
        for r in mpc_rates_hz
        for lat in latencies_s
    ]
    return map_cells(envelope_cell, cells, jobs)


def envelope_summary(rows: Sequence[dict[str, object]]) -> str:
    """One line: unstable cells with the design's weights and with the rate weight, and
    the largest spectral radius of each."""
    n = len(rows)
    bad = sum(not r["stable"] for r in rows)
    bad_probe = sum(not r["stable_rate_weight"] for r in rows)
    worst = max(float(r["rho_per_sample"]) for r in rows)  # type: ignore[arg-type]
    worst_probe = max(float(r["rho_per_sample_rate_weight"]) for r in rows)  # type: ignore[arg-type]
    return (
        f"envelope: {bad}/{n} cells unstable (largest rho per period {worst:.4f}); with "
        f"Q_omega {RATE_WEIGHT_PROBE:g}: {bad_probe}/{n} ({worst_probe:.4f})"
    )

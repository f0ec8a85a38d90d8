"""Tables of the linear analysis: the CSV writer, the margin columns and ``paper_cases.csv``.

The rows of ``operating_points.csv`` come from :meth:`OperatingPoint.row` and those of
``stability_map.csv`` from :func:`stability_map`; :func:`margin_columns` are the
lifted margins and the settling prediction both tables carry; :func:`paper_case_rows`
builds the paper's three MPC cases (lifted verdict, MPC gain, margins) and keeps their
loops for the Bode plot.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import control

from capsule_cosim.harness.analysis.lifted_loop import LiftedLoop, lifted_loop
from capsule_cosim.harness.analysis.loop_case import PAPER_CASES, LoopCase, paper_case
from capsule_cosim.harness.analysis.margins import (
    delay_margin,
    lifted_gain_margin,
    loop_margins,
    loop_transfer,
)
from capsule_cosim.harness.analysis.settling import TRIAL_S, predict_settling

MAP_DELAY_SEARCH_S = 0.64
"""Delay-margin search limit of the stability map's cells, s (beyond it: inf)."""
PAPER_DELAY_SEARCH_S = 5.12
"""Delay-margin search limit of the paper cases, s."""


def write_csv(path: Path, rows: Sequence[Mapping[str, object]]) -> Path:
    """Write dict rows (the first row's keys are the header; floats to 10 significant digits).

    Parameters
    ----------
    path : Path
        CSV file to write.
    rows : sequence of mapping
        One mapping per row, all with the first row's keys.

    Returns
    -------
    Path
        ``path``.
    """
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def lifted_columns(lifted: LiftedLoop) -> dict[str, float | bool]:
    """The lifted loop's stability as table columns: ``spectral_radius`` (per MPC period
    T_s, ``rho_L^(T_s / T_L)`` of the monodromy over ``period_s`` T_L), ``stable`` and
    ``growth_rate_1_s`` (ln rho_L / T_L, 1/s)."""
    return {
        "spectral_radius": lifted.spectral_radius_per_sample,
        "stable": lifted.stable,
        "period_s": lifted.period,
        "growth_rate_1_s": lifted.growth_rate,
    }


def margin_columns(
    case: LoopCase, lifted: LiftedLoop, max_delay_s: float = MAP_DELAY_SEARCH_S
) -> dict[str, float | bool]:
    """Lifted margins and settling prediction of one loop, as table columns.

    ``delay_margin_input_s`` / ``delay_margin_measurement_s``: :func:`delay_margin`
    at the plant input / on the measurement path (inf: stable up to
    ``delay_search_max_s``; nan: the nominal loop is unstable); ``gain_low`` /
    ``gain_high``: :func:`lifted_gain_margin`; ``decay_rate_1_s``: sigma at theta_ref;
    ``path_gain``, ``initial_deviation_deg``, ``predicted_settling_s``: the prediction
    of :func:`predict_settling` for the maneuver from the plant's initial pitch;
    ``predicted_settles``: within the paper's 20 s trial.
    """
    k_low, k_high = lifted_gain_margin(case)
    pred = predict_settling(case, lifted=lifted)
    return {
        "delay_margin_input_s": delay_margin(case, "input", max_delay_s),
        "delay_margin_measurement_s": delay_margin(case, "measurement", max_delay_s),
        "delay_search_max_s": max_delay_s,
        "gain_low": k_low,
        "gain_high": k_high,
        "decay_rate_1_s": pred.decay_rate,
        "path_gain": pred.path_gain,
        "initial_deviation_deg": math.degrees(pred.initial_deviation),
        "predicted_settling_s": pred.settling_time,
        "predicted_settles": pred.settles_within(TRIAL_S, case.mpc.control_start_s),
    }


@dataclass(frozen=True)
class PaperCaseTable:
    """The paper's MPC cases: rows of ``paper_cases.csv`` and their loops for the Bode plot.

    Attributes
    ----------
    rows : list of dict
        One row per case of :data:`PAPER_CASES`.
    loops : dict of str to control.StateSpace
        Case description -> LTI loop L(z) broken at the plant input (:func:`loop_transfer`).
    margins : dict of str to tuple of float
        Case description -> (gain margin 1, phase margin deg, phase-crossover rad/s,
        gain-crossover rad/s) from :func:`confirmed_margins`.
    """

    rows: list[dict[str, object]]
    loops: dict[str, control.StateSpace]
    margins: dict[str, tuple[float, float, float, float]]


def paper_case_rows(
    margins: bool = True, max_delay_s: float = PAPER_DELAY_SEARCH_S
) -> PaperCaseTable:
    """Rows of ``paper_cases.csv`` and the loops and margins for the Bode plot.

    Parameters
    ----------
    margins : bool
        Add the lifted margins and the settling prediction (:func:`margin_columns`).
    max_delay_s : float
        Delay-margin search limit, s.
    """
    rows: list[dict[str, object]] = []
    loops: dict[str, control.StateSpace] = {}
    lti: dict[str, tuple[float, float, float, float]] = {}
    for name, label in PAPER_CASES.items():
        case = paper_case(name)
        lf = lifted_loop(case)
        m = loop_margins(lf)
        fb = lf.feedback
        K = fb.K[0]
        row: dict[str, object] = {
            "case": name,
            "description": label,
            "mpc_rate_hz": case.mpc.rate_hz,
            "camera_rate_hz": case.camera.hold_rate_hz,
            "estimator": case.estimator_name,
            "theta_op_deg": math.degrees(fb.theta_op),
            "K_theta_a_per_rad": float(K[0]),
            "K_omega_a_s_per_rad": float(K[1]),
            "K_i": float(K[2]),
            "K_prev": fb.K_prev,
            "K_d": fb.K_d,
            "d_gain": fb.d_gain,
            **lifted_columns(lf),
        }
        if margins:
            row.update(margin_columns(case, lf, max_delay_s))
        row.update(
            {
                "gain_margin": m.gain_margin,
                "gain_margin_db": 20 * math.log10(m.gain_margin) if m.gain_margin > 0 else math.nan,
                "phase_margin_deg": m.phase_margin_deg,
                "w_phase_crossover_rad_s": m.w_gain_rad_s,
                "w_gain_crossover_rad_s": m.w_phase_rad_s,
                "lti_spectral_radius": m.lti_spectral_radius,
                "lti_stable": m.lti_spectral_radius < 1.0,
            }
        )
        rows.append(row)
        loops[label] = loop_transfer(lf)
        lti[label] = (m.gain_margin, m.phase_margin_deg, m.w_gain_rad_s, m.w_phase_rad_s)
    return PaperCaseTable(rows=rows, loops=loops, margins=lti)


def paper_case_marks(rows: Sequence[Mapping[str, object]]) -> list[tuple[str, float, float, str]]:
    """(estimator, MPC rate Hz, camera rate Hz, case) of each paper case, for the map's marks."""
    return [
        (
            str(r["estimator"]),
            float(str(r["mpc_rate_hz"])),
            float(str(r["camera_rate_hz"])),
            str(r["case"]),
        )
        for r in rows
    ]


def paper_case_summary(rows: Sequence[Mapping[str, object]]) -> list[str]:
    """One line per paper case: lifted verdict, margins and predicted settling."""
    out = []
    for r in rows:
        line = (
            f"{r['case']}: spectral radius {r['spectral_radius']:.4f} per T_s -> "
            f"{'stable' if r['stable'] else 'UNSTABLE'}"
        )
        if "delay_margin_input_s" in r:
            line += (
                f"; delay margin {_ms(r['delay_margin_input_s'])} (input), "
                f"{_ms(r['delay_margin_measurement_s'])} (measurement); "
                f"gain {r['gain_low']:.3g} to {r['gain_high']:.3g}; "
                f"decay {r['decay_rate_1_s']:.3g} 1/s; "
                f"predicted settling {r['predicted_settling_s']:.3g} s"
            )
        out.append(line)
    return out


def _ms(value: object) -> str:
    v = float(str(value))
    return f"{v * 1e3:.0f} ms" if math.isfinite(v) else str(v)

"""Tables of the linear analysis: the CSV writer and the rows of ``paper_cases.csv``.

The rows of ``operating_points.csv`` come from :meth:`OperatingPoint.row` and those of
``stability_map.csv`` from :func:`stability_map`; :func:`paper_case_rows` builds the
paper's three MPC cases (lifted verdict, MPC gain, margins) and keeps their loops for
the Bode plot.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import control

from capsule_cosim.harness.analysis.lifted_loop import lifted_loop
from capsule_cosim.harness.analysis.loop_case import PAPER_CASES, paper_case
from capsule_cosim.harness.analysis.margins import loop_margins, loop_transfer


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
        gain-crossover rad/s) from :func:`control.margin`.
    """

    rows: list[dict[str, object]]
    loops: dict[str, control.StateSpace]
    margins: dict[str, tuple[float, float, float, float]]


def paper_case_rows(gain_range: bool = True) -> PaperCaseTable:
    """Rows of ``paper_cases.csv`` and the loops and margins for the Bode plot.

    Parameters
    ----------
    gain_range : bool
        Bisect the exact lifted gain range (``lifted_gain_low/high``; nan otherwise).
    """
    rows: list[dict[str, object]] = []
    loops: dict[str, control.StateSpace] = {}
    margins: dict[str, tuple[float, float, float, float]] = {}
    for name, label in PAPER_CASES.items():
        case = paper_case(name)
        lf = lifted_loop(case)
        m = loop_margins(lf, lifted_range=gain_range)
        K = lf.feedback.K[0]
        rows.append(
            {
                "case": name,
                "description": label,
                "mpc_rate_hz": case.mpc.rate_hz,
                "camera_rate_hz": case.camera.hold_rate_hz,
                "estimator": case.estimator_name,
                "theta_op_deg": math.degrees(lf.feedback.theta_op),
                "K_theta_a_per_rad": float(K[0]),
                "K_omega_a_s_per_rad": float(K[1]),
                "K_i": float(K[2]),
                "K_prev": lf.feedback.K_prev,
                "period_s": lf.period,
                "spectral_radius": lf.spectral_radius_per_sample,
                "growth_rate_1_s": lf.growth_rate,
                "stable": lf.stable,
                "gain_margin": m.gain_margin,
                "gain_margin_db": 20 * math.log10(m.gain_margin) if m.gain_margin > 0 else math.nan,
                "phase_margin_deg": m.phase_margin_deg,
                "w_phase_crossover_rad_s": m.w_gain_rad_s,
                "w_gain_crossover_rad_s": m.w_phase_rad_s,
                "lti_spectral_radius": m.lti_spectral_radius,
                "lti_stable": m.lti_spectral_radius < 1.0,
                "lifted_gain_low": m.lifted_gain_range[0],
                "lifted_gain_high": m.lifted_gain_range[1],
            }
        )
        loops[label] = loop_transfer(lf)
        margins[label] = (m.gain_margin, m.phase_margin_deg, m.w_gain_rad_s, m.w_phase_rad_s)
    return PaperCaseTable(rows=rows, loops=loops, margins=margins)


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
    """One line per paper case: lifted verdict and the LTI approximation's margins."""
    return [
        f"{r['case']}: spectral radius {r['spectral_radius']:.3f} per T_s -> "
        f"{'stable' if r['stable'] else 'UNSTABLE'}; GM {r['gain_margin']:.3g}, "
        f"PM {r['phase_margin_deg']:.1f} deg (LTI approx.)"
        for r in rows
    ]

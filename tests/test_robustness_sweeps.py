"""The feedback-gain sweep: its cases and its verdict, without running a loop."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from capsule_cosim.components.closed_loop import operating_pattern, paper_config
from capsule_cosim.components.dynamics import pitch_mode_hz
from capsule_cosim.components.parameters import DIAGONAL
from capsule_cosim.harness.analysis.loop_case import LoopCase
from capsule_cosim.harness.robustness import sweeps
from capsule_cosim.harness.robustness.verdicts import (
    camera_rate,
    feedback_gain,
    horizon,
    rate_targets,
    stress,
    torque_scale,
)


@pytest.mark.parametrize("zeta", [0.005, 0.012])
def test_contact_damping_gives_the_pitch_mode_its_damping_ratio(zeta: float) -> None:
    cfg = sweeps._contact_damping(paper_config("mpc_cam30", "0to30"), zeta)
    model = LoopCase.from_loop_config(cfg).pitch_model()
    w_n = 2.0 * math.pi * pitch_mode_hz(model, cfg.theta_ref)
    assert cfg.plant.c_theta / (2.0 * model.I_p * w_n) == pytest.approx(zeta, rel=1e-12)
    assert cfg.controller.c_theta == cfg.plant.c_theta  # type: ignore[union-attr]


def test_feedback_gain_cases_scale_the_pitch_weight_over_every_rate() -> None:
    cases = list(sweeps.feedback_gain_cases())
    per_design = len(sweeps.GAIN_CAMERA_SEEDS) * (len(sweeps.GAIN_CAMERA_RATES_HZ) + 1) + 1
    designs = (
        len(sweeps.CONTACT_DAMPING_RATIOS)
        * len(sweeps.FEEDBACK_CUTOFFS_HZ)
        * len(sweeps.Q_THETA_SCALES)
    )
    assert len(cases) == designs * per_design
    base = paper_config("mpc_cam30", "0to30").controller.Q_theta  # type: ignore[union-attr]
    for case in cases:
        q = case.config.controller.Q_theta  # type: ignore[union-attr]
        assert q == pytest.approx(case.labels["q_theta_scale"] * base)
        assert case.config.camera.hold_rate_hz == case.labels["camera_hz"]
        assert case.config.estimator.feedback_cutoff_hz == case.labels["feedback_cutoff_hz"]
        assert case.loop_figures
        delayed = case.config.camera.latency_s > 0.0
        assert case.exchange == ("jacobi" if delayed else "gauss-seidel")
        assert not delayed or case.labels["camera_hz"] == 30.0
        quiet = case.config.camera.noise == 0.0
        assert case.labels["camera_noise_deg"] == (0.0 if quiet else pytest.approx(0.3))
        assert not quiet or (case.labels["camera_hz"] == 30.0 and not delayed)
    quiet_cases = [c for c in cases if c.config.camera.noise == 0.0]
    assert len(quiet_cases) == designs


def _write(
    path: Path,
    designs: dict[str, dict[float, bool]],
    delayed_settles: bool,
    settling_s: float = 4.0,
) -> Path:
    """A feedback_gain table: per design, the camera rates and whether each settles."""
    rows = []
    for scale, rates in designs.items():
        for rate, settles in rates.items():
            rows.append(_row(scale, rate, 0.0, "gauss-seidel", settles, settling_s))
        rows.append(_row(scale, 30.0, 0.033, "jacobi", delayed_settles, settling_s))
        rows.append(_row(scale, 30.0, 0.0, "gauss-seidel", False, settling_s, noise_deg=0.0))
    return _table(path, list(rows[0]), [list(r.values()) for r in rows])


def _row(
    scale: str,
    rate: float,
    latency: float,
    exchange: str,
    settles: bool,
    settling_s: float,
    noise_deg: float = 0.3,
) -> dict[str, object]:
    return {
        "damping_ratio": "model",
        "feedback_cutoff_hz": 3.0,
        "q_theta_scale": scale,
        "camera_hz": rate,
        "camera_latency_s": latency,
        "camera_noise_deg": noise_deg,
        "exchange": exchange,
        "camera_seed": 2,
        "settling_time_s": settling_s if settles else "",
        "overshoot_deg": 1.0,
        "residual_p2p_deg": 0.5 if settles else 7.0,
        "rho_per_sample": 0.995 if settles else 1.01,
    }


def test_feedback_gain_names_the_design_that_reaches_the_threshold(tmp_path: Path) -> None:
    everywhere = {3.0: True, 5.0: True, 10.0: True, 30.0: True}
    threshold = {3.0: False, 5.0: False, 10.0: True, 30.0: True}
    path = _write(tmp_path / "a.csv", {"1.0": everywhere, "1000.0": threshold}, True)
    ok, text = feedback_gain(path)
    assert ok
    assert text.startswith(
        "threshold reached by: ['zeta model low-pass 3 Hz Q_theta x1000']; linear window"
        " (5 Hz rho >= 1.0085, 30 Hz at 33 ms rho < 1): ['zeta model low-pass 3 Hz Q_theta x1000']"
    )
    assert (
        "zeta model low-pass 3 Hz Q_theta x1: settles at 3,5,10,30 Hz, 33 ms settles, 30 Hz 4.0-4.0 s"
        " (residual 0.5 deg, 7.0 deg without the camera's noise), 5 Hz rho 0.9950,"
        " 30 Hz at 33 ms rho 0.9950" in text
    )


def test_feedback_gain_needs_camera_30hz_in_its_band(tmp_path: Path) -> None:
    threshold = {3.0: False, 5.0: False, 10.0: True, 30.0: True}
    path = _write(tmp_path / "c.csv", {"1000.0": threshold}, True, settling_s=8.6)
    ok, text = feedback_gain(path)
    assert not ok
    assert "30 Hz 8.6-8.6 s" in text


def test_feedback_gain_needs_the_delayed_camera_to_settle(tmp_path: Path) -> None:
    threshold = {3.0: False, 5.0: False, 10.0: True, 30.0: True}
    ok, text = feedback_gain(_write(tmp_path / "b.csv", {"1000.0": threshold}, False))
    assert not ok
    assert text.startswith(
        "threshold reached by: none; linear window (5 Hz rho >= 1.0085, 30 Hz at 33 ms"
        " rho < 1): none; zeta model low-pass 3 Hz Q_theta x1000: settles at 10,30"
    )
    assert "33 ms does not" in text


def test_camera_rate_rejects_a_reversal(tmp_path: Path) -> None:
    path = tmp_path / "camera_rate.csv"
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["camera_hz", "camera_seed", "settling_time_s", "overshoot_deg"])
        for rate, ts in [(3.0, ""), (5.0, ""), (10.0, "4.0"), (15.0, ""), (30.0, "3.5")]:
            writer.writerow([rate, 2, ts, 1.0])
    ok, text = camera_rate(path)
    assert not ok
    assert text == "settled fraction: 3 Hz 0%, 5 Hz 0%, 10 Hz 100%, 15 Hz 0%, 30 Hz 100%"


def _table(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def test_torque_scale_needs_every_alpha_in_the_band(tmp_path: Path) -> None:
    header = ["strategy", "maneuver", "plant_alpha", "settling_time_s", "overshoot_deg"]
    rows: list[list[object]] = [
        ["mpc_cam30", "0to30", 1.0, 4.2, 1.0],
        ["mpc_ekf_cam1", "0to30", 1.0, 4.3, 1.0],
        ["mpc_cam30", "0to30", 1.05, 6.5, 1.0],
        ["mpc_ekf_cam1", "0to30", 1.05, "", 3.0],
    ]
    ok, text = torque_scale(_table(tmp_path / "t.csv", header, rows))
    assert not ok
    assert text == "alpha 1.0: 4.20-4.30 s (2/2 settled); alpha 1.05: 6.50-6.50 s (1/2 settled)"
    ok, _ = torque_scale(_table(tmp_path / "u.csv", header, rows[:2]))
    assert ok


def test_horizon_cases_set_the_horizon_and_the_verdict_needs_every_case_settled(
    tmp_path: Path,
) -> None:
    cases = list(sweeps.horizon_cases())
    assert len(cases) == len(sweeps.HORIZONS) * 2 * 2 * 2
    for case in cases:
        assert case.config.controller.N_p == case.labels["N_p"]  # type: ignore[union-attr]
        assert case.exchange == case.labels["exchange"]
    header = ["strategy", "maneuver", "N_p", "exchange", "settling_time_s"]
    rows: list[list[object]] = [
        ["mpc_cam30", "0to30", 5, "jacobi", 6.5],
        ["mpc_ekf_cam1", "90to30", 5, "jacobi", 5.5],
        ["mpc_cam30", "90to30", 10, "jacobi", ""],
    ]
    ok, text = horizon(_table(tmp_path / "h.csv", header, rows))
    assert not ok
    assert text == (
        "N_p 5: 5.50-6.50 s (2/2 settled, 1 in 2-6 s); N_p 10: none (0/1 settled, 0 in 2-6 s)"
    )
    ok, _ = horizon(_table(tmp_path / "g.csv", header, rows[:2]))
    assert ok


def test_rate_targets_lists_the_unsettled_and_the_slowest_rate(tmp_path: Path) -> None:
    header = ["strategy", "maneuver", "target_deg", "mpc_hz", "jitter_s", "settling_time_s"]
    rows: list[list[object]] = [
        ["mpc_cam30", "0to30", 30.0, 6.0, 0.0, 4.5],
        ["mpc_cam30", "0to30", 40.0, 6.0, 0.0, ""],
        ["mpc_cam30", "0to30", 40.0, 10.0, 0.0, 5.3],
        ["mpc_cam30", "0to30", 40.0, 10.0, 0.05, ""],
        ["mpc_cam30", "0to30", 30.0, 10.0, 0.05, 4.7],
    ]
    ok, text = rate_targets(_table(tmp_path / "r.csv", header, rows))
    assert not ok
    assert text == (
        "3/5 settle; not settled: ['mpc_cam30 0to30 40.0 deg 6 Hz', "
        "'mpc_cam30 0to30 40.0 deg 100-150 ms']; "
        "at 6 Hz: 30.0 deg 4.5-4.5 s (1/1), 40.0 deg none (0/1); "
        "100-150 ms: 40.0 deg none (0/1), 30.0 deg 4.7-4.7 s (1/1)"
    )


def test_stress_cases_draw_every_quantity_within_its_range_and_the_same_each_time() -> None:
    cases = list(sweeps.stress_cases())
    assert len(cases) == sweeps.STRESS_CASES
    assert [c.labels for c in cases] == [c.labels for c in sweeps.stress_cases()]
    lo, hi = sweeps.STRESS_TARGETS_DEG
    for case in cases:
        cfg, labels = case.config, case.labels
        assert lo <= labels["target_deg"] <= hi
        assert cfg.theta_ref == pytest.approx(math.radians(labels["target_deg"]), abs=1e-15)
        assert case.exchange == labels["exchange"]
        assert cfg.plant.substep_s == labels["substep_s"] in sweeps.STRESS_SUBSTEPS_S
        assert 0.0 <= cfg.camera.latency_s == labels["camera_latency_s"] <= sweeps.STRESS_LATENCY_S
        assert cfg.camera.seed == labels["camera_seed"] and cfg.imu.seed == labels["imu_seed"]
        assert cfg.controller.rate_hz == labels["mpc_hz"]  # type: ignore[union-attr]
        assert cfg.controller.jitter_s == labels["jitter_s"]  # type: ignore[union-attr]
        assert labels["jitter_s"] == 0.0 or labels["mpc_hz"] == 10.0
        diagonal = operating_pattern(cfg.controller, cfg.theta_ref) == DIAGONAL
        assert labels["pattern"] == ("diagonal" if diagonal else "blend")
    # every drawn quantity takes more than one value
    for key in ("strategy", "maneuver", "pattern", "exchange", "substep_s", "mpc_hz", "jitter_s"):
        assert len({c.labels[key] for c in cases}) > 1, key


def test_stress_verdict_groups_by_pattern_and_names_the_unsettled(tmp_path: Path) -> None:
    header = [
        "strategy", "maneuver", "target_deg", "pattern", "exchange",
        "camera_latency_s", "mpc_hz", "jitter_s", "settling_time_s",
    ]  # fmt: skip
    rows: list[list[object]] = [
        ["mpc_cam30", "0to30", 12.5, "diagonal", "jacobi", 0.01, 10.0, 0.0, 3.0],
        ["mpc_ekf_cam1", "90to30", 30.0, "diagonal", "gauss-seidel", 0.0, 10.0, 0.05, 6.5],
        ["mpc_cam30", "0to30", 38.0, "blend", "jacobi", 0.0243, 6.0, 0.0, ""],
    ]
    ok, text = stress(_table(tmp_path / "s.csv", header, rows))
    assert not ok
    assert text == (
        "diagonal (12.5-30 deg): 2/2 settle, 1 in 2-6 s, median 4.75 s, slowest 6.50 s "
        "(mpc_ekf_cam1 90to30 30 deg 100-150 ms 0 ms gauss-seidel); blend (38-38 deg): 0/1 "
        "settle; not settled: ['mpc_cam30 0to30 38 deg 6 Hz 24.3 ms jacobi']"
    )
    ok, _ = stress(_table(tmp_path / "t.csv", header, rows[:2]))
    assert ok

"""The lifted stability verdict against the nonlinear simulation (``capsule-cosim run``).

For each of the paper's MPC cases (0 -> 30 deg) the exact linear periodic model of the
sampled loop (capsule_cosim.harness.analysis.model.lifted_loop) says stable or unstable; the nonlinear
co-simulation, run through ``capsule-cosim run --backend inprocess``, says settled or
not. They must agree; a lifted spectral radius within MARGIN of 1 counts as marginal
and is accepted either way (stated margin of the issue).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from capsule_cosim.harness.analysis import model as an
from capsule_cosim.harness.cli.main import main as cli_main

STOP_TIME_S = 20.0
MARGIN = 0.02
"""|rho per T_s - 1| below this is marginal: either verdict of the simulation agrees."""
PAPER_EXPECTATION = {"mpc_cam30": True, "mpc_cam5": False, "mpc_ekf_cam1": True}


def _run_metrics(name: str, out: Path) -> dict[str, object]:
    code = cli_main(
        [
            "run",
            name,
            "--backend",
            "inprocess",
            "--stop-time",
            str(STOP_TIME_S),
            "--out",
            str(out),
            "--no-plot",
        ]
    )
    assert code == 0
    return json.loads((out / "metrics.json").read_text())  # type: ignore[no-any-return]


@pytest.mark.slow
@pytest.mark.parametrize("strategy", list(an.PAPER_CASES))
def test_stability_map_agrees_with_capsule_cosim_run(strategy: str, tmp_path: Path) -> None:
    scenario = f"{strategy}_0to30"
    if not (Path(__file__).parents[1] / "ssp_scenarios" / scenario).is_dir():
        pytest.skip(f"scenario {scenario} not generated")
    lf = an.lifted_loop(an.paper_case(strategy))
    rho = lf.spectral_radius_per_sample
    metrics = _run_metrics(scenario, tmp_path / scenario)
    settled = bool(metrics["settled"])
    paper = PAPER_EXPECTATION[strategy]
    msg = (
        f"{strategy}: lifted rho = {rho:.3f} per T_s ({'stable' if lf.stable else 'unstable'}), "
        f"simulation {'settled' if settled else 'did not settle'} "
        f"(settling {metrics['settling_time_s']} s), paper: {'stable' if paper else 'unstable'}"
    )
    print(msg)
    if abs(rho - 1.0) > MARGIN:
        assert lf.stable == settled, msg


def test_analyze_command_writes_every_output(tmp_path: Path) -> None:
    out = tmp_path / "analysis"
    code = cli_main(
        [
            "analyze",
            "--out",
            str(out),
            "--step-deg",
            "15",
            "--mpc-rates",
            "8",
            "--camera-rates",
            "5,30",
            "--no-gain-range",
        ]
    )
    assert code == 0
    for name in (
        "operating_points.csv",
        "stability_map.csv",
        "paper_cases.csv",
        "pole_map.png",
        "bode_30deg.png",
        "stability_map.png",
        "README.md",
    ):
        assert (out / name).is_file(), name
    header = (out / "stability_map.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["mpc_rate_hz", "camera_rate_hz", "estimator", "spectral_radius", "stable"]
    ops = (out / "operating_points.csv").read_text().splitlines()
    assert len(ops) == 1 + 2 * 7
    for col in (
        "theta0_deg",
        "mode",
        "i0_a",
        "wn_rad_s",
        "zeta",
        "controllable",
        "observable_theta",
    ):
        assert col in ops[0].split(",")
    assert math.isfinite(float(ops[3].split(",")[2]))

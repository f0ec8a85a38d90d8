"""The paper scenarios with native physics (``<name>_native``): same loop, same verdicts.

The native variant swaps the plant, driver, IMU and camera for the C FMUs and keeps
everything else. Over the 20 s trial it gives the Python scenario's settling verdict,
and its settling time within :data:`SETTLING_TOLERANCE_S` (the sensors draw different
random streams; the EKF's settling time moves by about 0.2 s between noise seeds).
With the sensor noise off, the plant and driver path is the Python one to 1e-9.
"""

from __future__ import annotations

import dataclasses
import math
import zipfile
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from capsule_cosim.harness.cli.main import main as cli_main
from capsule_cosim.harness.fmu.native import skip_reason
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.paper.reproduce import Reproduction
from capsule_cosim.harness.run.session import RecordedRun, record_run
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, paper_scenario
from capsule_cosim.harness.scenarios.native import NATIVE_SLOTS
from capsule_cosim.harness.scenarios.resolve import KNOWN_NAMES, generated_scenario, resolve
from capsule_cosim.harness.ssp import SSD_NAME, source_files

needs_compiler = pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))

SETTLING_TOLERANCE_S = 0.5
"""Largest difference of the settling times, Python against native physics, s."""
NOISE_OFF = ("camera.noise=0", "imu.gyro_noise=0", "imu.acc_noise=0", "imu.gyro_bias_walk=0")


def run(
    name: str, out: Path, stop: float | None = None, overrides: tuple[str, ...] = ()
) -> RecordedRun:
    """``capsule-cosim run NAME`` on the FMU backend, in this process."""
    path = resolve(name, "fmu", log=lambda _: None)
    stop_time = None if stop is None else Fraction(stop)
    return record_run(path, "fmu", out, stop_time, plot=False, overrides=overrides)


def test_native_variant_differs_only_in_the_four_sources() -> None:
    for name in SCENARIO_NAMES:
        py = paper_scenario(name)
        nat = generated_scenario(f"{name}_native")
        assert f"{name}_native" in KNOWN_NAMES
        assert nat.name == f"{name}_native"
        swapped = {a.name for a, b in zip(py.components, nat.components, strict=True) if a != b}
        assert swapped == {"plant", "driver", "imu", "camera"}, name
        for a, b in zip(py.components, nat.components, strict=True):
            assert a.name == b.name
            if a.name in NATIVE_SLOTS:
                assert b.source == f"resources/{NATIVE_SLOTS[a.name]}.fmu"
                assert dataclasses.replace(b, source=a.source, description=a.description) == a
            else:
                assert b == a
        assert (nat.connections, nat.recorded, nat.events) == (
            py.connections,
            py.recorded,
            py.events,
        )
        assert (nat.base_step, nat.stop_time) == (py.base_step, py.stop_time)
        py_files, nat_files = source_files(py), source_files(nat)
        assert py_files.keys() == nat_files.keys()
        for member in py_files.keys() - {SSD_NAME}:  # the .ssv parameter sets
            assert nat_files[member] == py_files[member], member


def test_native_variant_needs_the_fmu_backend() -> None:
    with pytest.raises(UserError, match=r"mpc_cam30_0to30_native: .* use --backend fmu"):
        resolve("mpc_cam30_0to30_native", "inprocess")


def test_no_compiler_is_one_line_and_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    out = tmp_path / "out"
    rc = cli_main(["run", "mpc_ekf_cam1_0to30_native", "--out", str(out), "--no-plot"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "mpc_ekf_cam1_0to30_native" in err[0] and "no C compiler" in err[0]
    assert "Traceback" not in err[0]
    assert not out.exists()


@needs_compiler
@pytest.mark.slow
@pytest.mark.long
@pytest.mark.parametrize("name", ["mpc_cam30_0to30", "mpc_ekf_cam1_0to30"])
def test_same_settling_verdict_as_python_over_the_trial(name: str, tmp_path: Path) -> None:
    py = run(name, tmp_path / "python")
    nat = run(f"{name}_native", tmp_path / "native")
    with zipfile.ZipFile(resolve(f"{name}_native", "fmu", log=lambda _: None)) as zf:
        members = set(zf.namelist())
    assert {f"resources/{m}.fmu" for m in NATIVE_SLOTS.values()} <= members
    assert not {"resources/CapsulePlant.fmu", "resources/Imu.fmu"} & members
    for m in (py.metrics, nat.metrics):
        assert m["completed"] is True and m["stop_time_s"] == pytest.approx(20.0)
    assert py.metrics["settled"] is True  # the paper's verdict for both scenarios
    assert nat.metrics["settled"] is py.metrics["settled"]
    ts_py, ts_nat = py.metrics["settling_time_s"], nat.metrics["settling_time_s"]
    assert abs(ts_nat - ts_py) <= SETTLING_TOLERANCE_S, (ts_py, ts_nat)


@needs_compiler
@pytest.mark.slow
def test_a_rate_given_for_the_run_moves_the_native_scenarios_steps_too(tmp_path: Path) -> None:
    # At 12.5 Hz the controller steps every 80 ms; kept at the scenario's 100 ms, it
    # published a new command only every other period and settled in 10 s.
    stop, rate = 6.0, ("controller.rate_hz=12.5",)
    rows = {}
    for variant in ("mpc_cam30_0to30", "mpc_cam30_0to30_native"):
        done = run(variant, tmp_path / variant, stop, NOISE_OFF + rate)
        assert done.metrics["completed"] is True
        rows[variant] = read_csv(str(tmp_path / variant / "results.csv"))
    py, nat = rows["mpc_cam30_0to30"], rows["mpc_cam30_0to30_native"]
    assert float(np.max(np.abs(py["plant.theta"] - nat["plant.theta"]))) <= math.radians(1e-9)
    assert list(py["controller.u1"]) == list(nat["controller.u1"])


@needs_compiler
@pytest.mark.slow
def test_noise_free_plant_and_driver_path_equals_python(tmp_path: Path) -> None:
    name = "mpc_ekf_cam1_90to30"  # the fall from the upper stop, pre-actuation, the EKF
    stop = 8.0
    rows = {}
    for variant in (name, f"{name}_native"):
        done = run(variant, tmp_path / variant, stop, NOISE_OFF)
        assert done.metrics["completed"] is True
        rows[variant] = read_csv(str(tmp_path / variant / "results.csv"))
    py, nat = rows[name], rows[f"{name}_native"]
    assert len(py) == len(nat) == round(stop * 1000) + 1
    assert list(py["time"]) == list(nat["time"])
    theta_deg = np.degrees(np.abs(py["plant.theta"] - nat["plant.theta"]))
    assert float(theta_deg.max()) <= 1e-9
    for k in range(1, 5):
        assert float(np.max(np.abs(py[f"driver.i{k}"] - nat[f"driver.i{k}"]))) <= 1e-9
    # The trajectory is not trivial: it falls from 90 deg and comes up to 30 deg.
    assert math.degrees(float(py["plant.theta"][-1])) == pytest.approx(30.0, abs=2.5)
    assert math.degrees(float(np.min(py["plant.theta"]))) < 10.0


@pytest.mark.slow
@pytest.mark.long
@needs_compiler
def test_reproduce_with_native_physics_gives_the_papers_verdicts(
    tmp_path: Path, paper_reproduction: Reproduction
) -> None:
    from capsule_cosim.harness.paper.reproduce import reproduce

    quiet = lambda _line: None  # noqa: E731
    native = reproduce(tmp_path / "native", jobs=2, native=True, show_progress=False, log=quiet)
    python = paper_reproduction  # the in-process reproduction of the session
    # claims decided by margins smaller than the native/Python noise difference (the
    # fusion-cost tie and the peak-current margin, docs/calibration.md) are left out
    ties = {
        "fusion_costs_1to2s",
        "fusion_more_overshoot",
        "mpc_cam30_fastest",
        "no_larger_current",
        "ordering_consistent",
    }
    verdicts = [
        {c["id"]: c["passed"] for c in r.claims if c["id"] not in ties} for r in (native, python)
    ]
    assert len(verdicts[0]) >= 9
    assert verdicts[0] == verdicts[1]
    assert set(native.runs) == set(SCENARIO_NAMES)  # reported under the paper's names
    assert "Native physics" in (tmp_path / "native" / "README.md").read_text()
    assert "Native physics" not in (python.out / "README.md").read_text()

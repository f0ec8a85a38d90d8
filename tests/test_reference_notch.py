"""The estimator's notch follows a reference step, as it follows a target given for a run.

The notch rejects the pitch mode at the target, and the mode moves with the target
(2.4 Hz at 10 deg, 5.3 Hz at 30 deg): a timed 'set' of ``controller.theta_ref`` moves
the tunable ``notch_hz`` with it (``harness.scenarios.operating_point.notch_events``).
"""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from test_fmu_support import built_fmus

from capsule_cosim.components.closed_loop import operating_mode_hz
from capsule_cosim.components.estimators import CameraOnlyEstimator
from capsule_cosim.components.filters import FeedbackFilter
from capsule_cosim.components.parameters import CameraOnlyParams, MpcParams
from capsule_cosim.components.plant import Plant
from capsule_cosim.harness.master import SlaveError, TimedEvent
from capsule_cosim.harness.master.fmu_slave import FmuSlave
from capsule_cosim.harness.master.slaves import BlockSlave, Slave
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.scenarios.catalogue import paper_scenario, with_start_values
from capsule_cosim.harness.scenarios.operating_point import notch_events
from capsule_cosim.harness.ssp import load_scenario, pack, write_sources

TEN = math.radians(10.0)


def _step(t: float, rad: float, variable: str = "controller.theta_ref") -> TimedEvent:
    return TimedEvent(Fraction(t), variable, "set", rad)


# --- the filter and the Block ------------------------------------------------------------


def test_retuned_filter_keeps_its_output_and_rejects_the_new_mode() -> None:
    f = FeedbackFilter(1.0, 5.29, 0.5)
    dt, new = 0.01, 2.4
    t = 0.0
    for _ in range(300):  # settle on a held 0.3 rad
        t += dt
        f.update(0.3, t)
    before = float(f.state[0])  # type: ignore[index]
    f.retune(new)
    assert float(f.state[0]) == before  # type: ignore[index]
    # a sine at the new centre is rejected: the notch's zero at w_n
    out = []
    for _ in range(3000):
        t += dt
        out.append(f.update(0.3 + 0.05 * math.sin(2.0 * math.pi * new * t), t)[0])
    tail = np.array(out[-500:])
    assert np.ptp(tail) < 0.05 * 2 * 0.05  # under 5 % of the input's peak to peak
    # the same sine through the old notch passes its low-pass alone: at 2.4 Hz a 1 Hz
    # critically damped low-pass keeps 1 / (1 + 2.4^2) = 15 %
    g = FeedbackFilter(1.0, 5.29, 0.5)
    out = [
        g.update(0.3 + 0.05 * math.sin(2.0 * math.pi * new * k * dt), k * dt)[0]
        for k in range(3000)
    ]
    assert np.ptp(out[-500:]) > 0.10 * 2 * 0.05


def test_only_a_tunable_parameter_is_tuned_and_a_refused_value_is_not_kept() -> None:
    est = CameraOnlyEstimator(CameraOnlyParams())
    est.tune("notch_hz", 2.4)
    assert est.params.notch_hz == 2.4 and est.feedback.notch_hz == 2.4
    with pytest.raises(ValueError, match="notch_hz"):
        est.tune("notch_hz", -1.0)
    assert est.params.notch_hz == 2.4
    with pytest.raises(ValueError, match="parameter rate_hz is not tunable"):
        est.tune("rate_hz", 10.0)
    with pytest.raises(ValueError, match="parameter theta0 is not tunable"):
        Plant().tune("theta0", 0.1)


@pytest.mark.parametrize("backend", ["fmu", "inprocess"])
def test_a_refused_tune_fails_the_set_on_both_backends(
    backend: str, tmp_path_factory: pytest.TempPathFactory
) -> None:
    # The FMU refuses the value with an error message and fmi2OK (pythonfmu), keeping
    # the old one; the master reports it as the in-process backend does, not silently.
    slave: Slave
    if backend == "fmu":
        fmus = built_fmus(tmp_path_factory.getbasetemp())
        slave = FmuSlave("estimator", fmus["CameraOnlyEstimator"], tmp_path_factory.mktemp("u"))
    else:
        slave = BlockSlave("estimator", "CameraOnlyEstimator")
    slave.setup({}, 0.0)
    try:
        slave.set_value("notch_hz", 2.4)
        assert slave.get_value("notch_hz") == 2.4
        with pytest.raises(SlaveError, match="notch_hz"):
            slave.set_value("notch_hz", -1.0)
        assert slave.get_value("notch_hz") == 2.4
    finally:
        slave.terminate()


# --- the scenario's events ---------------------------------------------------------------


def test_a_reference_step_brings_the_notch_of_the_new_target() -> None:
    s = dataclasses.replace(paper_scenario("mpc_cam30_0to30"), events=(_step(8.0, TEN),))
    events = notch_events(s)
    assert events[0] == s.events[0]
    (notch,) = events[1:]
    assert (notch.time, notch.variable, notch.action) == (Fraction(8), "estimator.notch_hz", "set")
    assert notch.value == pytest.approx(operating_mode_hz(MpcParams(), TEN), rel=1e-12)
    assert 2.0 < notch.value < 3.0  # type: ignore[operator]


def test_a_timed_notch_or_a_notch_switched_off_is_left_alone() -> None:
    base = paper_scenario("mpc_cam30_0to30")
    own = dataclasses.replace(base, events=(_step(8.0, TEN), _step(8.0, 3.0, "estimator.notch_hz")))
    assert notch_events(own) == own.events
    off = with_start_values(base, {"estimator": {"notch_hz": 0.0}})
    off = dataclasses.replace(off, events=(_step(8.0, TEN),))
    assert notch_events(off) == off.events


# --- the loop, on both backends ----------------------------------------------------------


@pytest.fixture(scope="module")
def stepped(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """mpc_cam30_0to30 with a step to 10 deg before control starts, packed with FMUs."""
    root = tmp_path_factory.mktemp("reference_notch")
    s = dataclasses.replace(paper_scenario("mpc_cam30_0to30"), events=(_step(0.5, TEN),))
    write_sources(s, root / "src")
    fmus = built_fmus(tmp_path_factory.getbasetemp())
    return pack(root / "src", root / "stepped.ssp", next(iter(fmus.values())).parent)


def _theta(path: Path, backend: str, stop: Fraction) -> np.ndarray:
    loaded = load_scenario(path, backend=backend)
    try:
        r = run_loaded(loaded, backend, stop_time=stop)
    finally:
        loaded.cleanup()
    assert r.error is None
    return np.degrees(r.data["plant.theta"])


def test_a_step_to_ten_degrees_settles_on_both_backends_alike(stepped: Path) -> None:
    # The notch at 5.3 Hz left the 10 deg mode to ring (20 deg peak to peak); moved with
    # the target it is rejected, and the run settles as one started at 10 deg does.
    fmu = _theta(stepped, "fmu", Fraction(12))
    inproc = _theta(stepped, "inprocess", Fraction(12))
    np.testing.assert_array_equal(fmu, inproc)
    late = fmu[-5000:]  # the last 5 s
    assert np.all(np.abs(late - 10.0) <= 2.5), (late.min(), late.max())

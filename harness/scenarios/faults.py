"""Fault scenarios beside the paper's: a settled 0 -> 30 deg loop, then a sensor fault.

Each scenario is a paper scenario (:mod:`.catalogue`) with one fault over
``[FAULT_START, FAULT_START + FAULT_DURATION)``, after the loop has settled, given as
data:

* a freeze is a pair of master events, ``override`` of the sensor's outputs (they then
  read their present value) and ``release`` (``docs/scenarios.md``);
* a random loss of samples, a latency jitter and a noise burst are sensor parameters
  (:class:`capsule_cosim.components.faults.SensorFaultParams`) in the sensor's ``.ssv``.

The loop is the fault-tolerant one: the estimator's health (``var_theta``, and the
EKF's ``age``) is wired to the MPC, which holds the current of its last reference
while the estimate is unfit (:class:`capsule_cosim.components.faults.FallbackParams`),
and the EKF gates camera outliers (``camera_gate``). The sources are written into
``ssp_scenarios/<name>/`` by :func:`generate_fault_sources` and run by name
(``capsule-cosim run fault_imu_freeze_ekf``). :func:`fault_figures` measures a run
against the acceptance bands.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from capsule_cosim.components.closed_loop import LoopConfig, paper_config
from capsule_cosim.components.parameters import SETTLING_BAND_DEG, EkfParams
from capsule_cosim.harness.master.manipulators import TimedEvent
from capsule_cosim.harness.scenarios.catalogue import DESCRIPTIONS, RECORDED, scenario_from_config
from capsule_cosim.harness.ssp import (
    ComponentSpec,
    ConnectionSpec,
    ConnectorSpec,
    Scenario,
    write_sources,
)
from capsule_cosim.harness.workspace import SCENARIO_SOURCES

FAULT_START = Fraction(8)
"""Start of every fault, s: the 0 -> 30 deg loops have settled by then (about 6 s)."""
FAULT_DURATION = Fraction(5)
"""Length of every fault, s."""
MANEUVER = "0to30"
"""The manoeuvre of the fault scenarios."""
FAULT_BAND_DEG = 5.0
"""The band the pitch must stay in after first settling, fault included, deg."""
RECOVERY_S = 3.0
"""Time after the fault's end within which the pitch is back in the settling band, s."""
CAMERA_GATE = 10.83
"""The EKF's camera gate in the fault scenarios: chi-square, 1 degree of freedom, 99.9 %."""

CAMERA_OUTPUTS = ("camera.theta_cam", "camera.frame")
"""What a frozen camera holds."""
IMU_OUTPUTS = ("imu.gyro", "imu.acc_x", "imu.acc_z", "imu.sample")
"""What a frozen IMU holds."""


@dataclass(frozen=True)
class Fault:
    """One fault scenario.

    Attributes
    ----------
    name : str
        Scenario name.
    strategy : str
        The paper strategy it starts from (``mpc_ekf_cam1``, ``mpc_cam30``).
    text : str
        What the fault is, for the description.
    freeze : tuple of str
        Outputs overridden (frozen) at the start and released at the end.
    imu, camera : tuple of (str, float)
        Sensor fault parameters (:class:`capsule_cosim.components.faults.SensorFaultParams`),
        acting over the fault window.
    """

    name: str
    strategy: str
    text: str
    freeze: tuple[str, ...] = ()
    imu: tuple[tuple[str, float], ...] = ()
    camera: tuple[tuple[str, float], ...] = ()


FAULTS = (
    Fault("fault_camera_freeze_ekf", "mpc_ekf_cam1", "camera frozen", freeze=CAMERA_OUTPUTS),
    Fault("fault_camera_freeze_cam30", "mpc_cam30", "camera frozen", freeze=CAMERA_OUTPUTS),
    Fault("fault_imu_freeze_ekf", "mpc_ekf_cam1", "IMU frozen", freeze=IMU_OUTPUTS),
    Fault(
        "fault_imu_loss_ekf",
        "mpc_ekf_cam1",
        "20 % of IMU samples lost",
        imu=(("dropout_prob", 0.2),),
    ),
    Fault(
        "fault_camera_jitter_cam30",
        "mpc_cam30",
        "camera latency jitter of 0-100 ms",
        camera=(("latency_jitter_s", 0.1),),
    ),
    Fault(
        "fault_camera_burst_ekf",
        "mpc_ekf_cam1",
        "camera noise burst of 10x its noise",
        camera=(("burst_scale", 10.0),),
    ),
)
"""The fault scenarios."""
FAULT_NAMES = tuple(f.name for f in FAULTS)


def fault(name: str) -> Fault:
    """The fault scenario called ``name``; ValueError naming the known ones if none."""
    for f in FAULTS:
        if f.name == name:
            return f
    raise ValueError(f"unknown fault scenario {name!r}; expected one of {', '.join(FAULT_NAMES)}")


def fault_config(f: Fault) -> LoopConfig:
    """The loop of ``f``: its paper case with the sensor faults and the EKF's camera gate."""
    cfg = paper_config(f.strategy, MANEUVER)
    window = {"fault_start_s": float(FAULT_START), "fault_duration_s": float(FAULT_DURATION)}
    estimator = cfg.estimator
    if isinstance(estimator, EkfParams):
        estimator = dataclasses.replace(estimator, camera_gate=CAMERA_GATE)
    return dataclasses.replace(
        cfg,
        imu=dataclasses.replace(cfg.imu, **window, **dict(f.imu)) if f.imu else cfg.imu,
        camera=dataclasses.replace(cfg.camera, **window, **dict(f.camera))
        if f.camera
        else cfg.camera,
        estimator=estimator,
    )


def _events(f: Fault) -> tuple[TimedEvent, ...]:
    end = FAULT_START + FAULT_DURATION
    return tuple(TimedEvent(FAULT_START, v, "override") for v in f.freeze) + tuple(
        TimedEvent(end, v, "release") for v in f.freeze
    )


def fault_scenario(name: str) -> Scenario:
    """The scenario of the fault called ``name``, with the estimator's health wired to the MPC."""
    f = fault(name)
    cfg = fault_config(f)
    ekf = isinstance(cfg.estimator, EkfParams)
    health = ("var_theta", "age") if ekf else ("var_theta",)
    base = scenario_from_config(
        name,
        cfg,
        f"{DESCRIPTIONS[f.strategy]}; 0 -> 30 deg; {f.text} over "
        f"[{float(FAULT_START):g}, {float(FAULT_START + FAULT_DURATION):g}) s; "
        "the MPC holds while the estimate is unfit",
    )
    outputs = ("age", "stale") if ekf else ()
    extra = {
        "controller": tuple(ConnectorSpec(v, "input") for v in health),
        "estimator": (ConnectorSpec("age", "output"), ConnectorSpec("stale", "output", "Integer"))
        if ekf
        else (),
    }

    def wired(c: ComponentSpec) -> ComponentSpec:
        return dataclasses.replace(c, connectors=(*c.connectors, *extra.get(c.name, ())))

    return dataclasses.replace(
        base,
        components=tuple(wired(c) for c in base.components),
        connections=(
            *base.connections,
            *(ConnectionSpec("estimator", v, "controller", v) for v in health),
        ),
        events=_events(f),
        recorded=(*RECORDED, "imu.sample", *(f"estimator.{v}" for v in outputs)),
    )


def all_fault_scenarios() -> Iterator[Scenario]:
    """The fault scenarios, in :data:`FAULTS` order."""
    for f in FAULTS:
        yield fault_scenario(f.name)


def generate_fault_sources(dest: Path = SCENARIO_SOURCES) -> list[Path]:
    """(Re)write ``dest/<name>/`` for every fault scenario; returns the folders."""
    out = []
    for s in all_fault_scenarios():
        write_sources(s, Path(dest) / s.name)
        out.append(Path(dest) / s.name)
    return out


@dataclass(frozen=True)
class FaultFigures:
    """A fault run measured against its bands (deg, s).

    Attributes
    ----------
    settled_s : float or None
        First time from control start at which the pitch is in the settling band.
    max_deviation_deg : float
        Largest ``|theta - theta_ref|`` from first settling to the end.
    fault_deviation_deg : float
        Largest ``|theta - theta_ref|`` during the fault.
    recovery_s : float
        Time from the fault's end until the pitch is in the settling band for good
        (0: it never left; inf: not back by the end of the run).
    """

    settled_s: float | None
    max_deviation_deg: float
    fault_deviation_deg: float
    recovery_s: float

    @property
    def accepted(self) -> bool:
        """Within +-5 deg after first settling and back in +-2.5 deg within 3 s."""
        return (
            self.settled_s is not None
            and self.settled_s < float(FAULT_START)
            and self.max_deviation_deg <= FAULT_BAND_DEG
            and self.recovery_s <= RECOVERY_S
        )


def fault_figures(
    t: np.ndarray, theta: np.ndarray, ref: float, control_start: float
) -> FaultFigures:
    """Measure a fault run: time ``t`` (s), pitch ``theta`` and reference ``ref`` (rad)."""
    dev = np.degrees(np.abs(theta - ref))
    inside = (t >= control_start) & (dev <= SETTLING_BAND_DEG)
    if not inside.any():
        return FaultFigures(None, math.inf, math.inf, math.inf)
    first = int(np.argmax(inside))
    start, end = float(FAULT_START), float(FAULT_START + FAULT_DURATION)
    during = (t >= start) & (t <= end)
    out_after = np.nonzero((t >= end) & (dev > SETTLING_BAND_DEG))[0]
    if out_after.size == 0:
        recovery = 0.0
    elif out_after[-1] == t.size - 1:
        recovery = math.inf
    else:
        recovery = float(t[out_after[-1] + 1]) - end
    return FaultFigures(
        settled_s=float(t[first]),
        max_deviation_deg=float(dev[first:].max()),
        fault_deviation_deg=float(dev[during].max()),
        recovery_s=recovery,
    )

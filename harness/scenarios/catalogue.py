"""The paper's eight scenarios, generated from code (one source of parameter values).

``{onoff, mpc_cam30, mpc_cam5, mpc_ekf_cam1} x {0to30, 90to30}`` (paper IV-B), e.g.
``mpc_ekf_cam1_90to30``. Every parameter value comes from
:func:`components.closed_loop.paper_config` (hence from the dataclass defaults of
``components/parameters.py``): after a recalibration, ``capsule-cosim build
--regenerate-sources`` rewrites ``ssp_scenarios/<name>/`` and a test checks the
committed sources equal the generated ones.

Communication steps (OSP ``StepSizeHint``):

* plant and drivers: 1 ms (the base step; continuous dynamics);
* camera: 1 ms, so its 33 ms latency and its 30 fps acquisitions are resolved to the
  millisecond (it keeps its own exact k/30 s clock inside a step);
* IMU and estimator: their own period 1/rate (20 ms at 50 Hz): they act only at
  ``k / rate``, and by the Gauss-Seidel rule the estimator at ``t`` uses the IMU
  sample of ``t``;
* controller: the gcd of its period, the control start and the pre-actuation start
  (25 ms for the 8 Hz MPC with starts at 0.85 s and 1 s; 10 ms for the 100 Hz
  on-off logic), so the pre-actuation window [0.85, 1.0) s and the one-period
  computation delay fall exactly on its communication points.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.components.closed_loop import MANEUVERS, STRATEGIES, LoopConfig, paper_config
from capsule_cosim.components.labview import LabviewLink, LinkParams
from capsule_cosim.components.parameters import EkfParams, MpcParams
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.master import gcd, rate_to_period, to_fraction
from capsule_cosim.harness.ssp import ComponentSpec, ConnectionSpec, ConnectorSpec, Scenario
from capsule_cosim.harness.workspace import SCENARIO_SOURCES

BASE_STEP = Fraction(1, 1000)
"""Base step and the step of the continuous components, s."""
STOP_TIME = Fraction(20)
"""Default stop time of the paper scenarios, s (on-off needs > 15 s to show it has not settled)."""

SCENARIO_NAMES = tuple(f"{s}_{m}" for s in STRATEGIES for m in MANEUVERS)

RECORDED = (
    "plant.theta",
    "plant.omega",
    "estimator.theta_hat",
    "estimator.omega_hat",
    "estimator.bias_hat",
    "estimator.var_theta",
    "camera.theta_cam",
    "camera.frame",
    "imu.gyro",
    *(f"controller.u{k}" for k in range(1, 5)),
    *(f"driver.i{k}" for k in range(1, 5)),
)
"""Variables recorded in results.csv."""

CONNECTIONS = (
    ("plant", "omega", "imu", "omega"),
    ("plant", "f_x", "imu", "f_x"),
    ("plant", "f_z", "imu", "f_z"),
    ("plant", "theta", "camera", "theta"),
    ("imu", "gyro", "estimator", "gyro"),
    ("imu", "acc_x", "estimator", "acc_x"),
    ("imu", "acc_z", "estimator", "acc_z"),
    ("imu", "sample", "estimator", "imu_sample"),
    ("camera", "theta_cam", "estimator", "theta_cam"),
    ("camera", "frame", "estimator", "frame"),
    ("estimator", "theta_hat", "controller", "theta_hat"),
    ("estimator", "omega_hat", "controller", "omega_hat"),
    *(("driver", f"i{k}", "controller", f"i{k}") for k in range(1, 5)),
    *(("controller", f"u{k}", "driver", f"u{k}") for k in range(1, 5)),
    *(("driver", f"i{k}", "plant", f"i{k}") for k in range(1, 5)),
)
"""The closed loop (paper Fig. 4)."""

EXTRA_OUTPUTS = {"estimator": ("bias_hat", "var_theta")}
"""Outputs declared as connectors (recorded by every importer) though not connected."""


def parse_name(name: str) -> tuple[str, str]:
    """``'mpc_cam5_90to30'`` -> ``('mpc_cam5', '90to30')``; ValueError if unknown."""
    for s in STRATEGIES:
        for m in MANEUVERS:
            if name == f"{s}_{m}":
                return s, m
    raise ValueError(f"unknown scenario {name!r}; expected one of {', '.join(SCENARIO_NAMES)}")


def _model_of(role: str, params: Any) -> str:
    for c in COMPONENTS.values():
        if c.role == role and isinstance(params, c.params):
            return c.name
    raise LookupError(f"no component for role {role} with {type(params).__name__}")


def _param_values(model: str, params: Any) -> list[tuple[str, float | int]]:
    out: list[tuple[str, float | int]] = []
    for f in COMPONENTS[model].fmi_parameters():
        v = getattr(params, f.name)
        out.append((f.name, int(v) if f.type in ("int", int) else float(v)))
    return out


def controller_step(params: Any) -> Fraction:
    """gcd of the controller period, its delay, the control start and the pre-actuation start, s."""
    parts = [rate_to_period(params.rate_hz)]
    delay = getattr(params, "delay_s", 0.0)
    if delay > 0:
        parts.append(to_fraction(delay))
    start = to_fraction(params.control_start_s)
    pre = start - to_fraction(params.preact_duration_s)
    parts += [t for t in (start, pre) if t > 0]
    return gcd(parts)


def scenario_from_config(name: str, cfg: LoopConfig, description: str) -> Scenario:
    """A scenario of the six-component loop with the parameters of ``cfg``."""
    roles: dict[str, Any] = {  # execution order, see capsule_cosim.harness.master.execution
        "imu": cfg.imu,
        "camera": cfg.camera,
        "estimator": cfg.estimator,
        "controller": cfg.controller,
        "driver": cfg.driver,
        "plant": cfg.plant,
    }
    used_in = {(d, v) for _, _, d, v in CONNECTIONS}
    used_out = {(s, v) for s, v, _, _ in CONNECTIONS}
    comps = []
    for role, params in roles.items():
        model = _model_of(role, params)
        block = COMPONENTS[model].block
        connectors = [
            ConnectorSpec(p.name, "input", p.kind)
            for p in block.INPUTS
            if (role, p.name) in used_in
        ] + [
            ConnectorSpec(p.name, "output", p.kind)
            for p in block.OUTPUTS
            if (role, p.name) in used_out or p.name in EXTRA_OUTPUTS.get(role, ())
        ]
        values = _param_values(model, params)
        if role == "controller":
            values.append(("theta_ref", float(cfg.theta_ref)))
        if role in ("plant", "driver") or role == "camera":
            step = BASE_STEP
        elif role == "controller":
            step = controller_step(params)
        else:
            step = rate_to_period(params.rate_hz)
        comps.append(
            ComponentSpec(
                name=role,
                source=f"resources/{model}.fmu",
                step=step,
                connectors=tuple(connectors),
                parameters=tuple(values),
                description=COMPONENTS[model].description,
            )
        )
    base = gcd([BASE_STEP, *(c.step for c in comps)])
    return Scenario(
        name=name,
        description=description,
        components=tuple(comps),
        connections=tuple(ConnectionSpec(*c) for c in CONNECTIONS),
        base_step=base,
        stop_time=STOP_TIME,
        recorded=RECORDED,
        record_step=BASE_STEP,
    )


DESCRIPTIONS = {
    "onoff": "on-off baseline, camera-only feedback at 30 Hz",
    "mpc_cam30": "MPC with camera-only feedback at 30 Hz",
    "mpc_cam5": "MPC with camera-only feedback held at 5 Hz",
    "mpc_ekf_cam1": "MPC with the EKF fusing the IMU and the camera held at 1 Hz",
}
MANEUVER_TEXT = {
    "0to30": "0 -> 30 deg",
    "90to30": "90 -> 30 deg with 0.3 A pre-actuation over [0.85, 1.0) s",
}


def paper_scenario(name: str) -> Scenario:
    """One of the eight paper scenarios (paper IV-B)."""
    strategy, maneuver = parse_name(name)
    cfg = paper_config(strategy, maneuver)
    text = f"{DESCRIPTIONS[strategy]}; {MANEUVER_TEXT[maneuver]}; control from t = 1 s"
    return scenario_from_config(name, cfg, text)


def all_paper_scenarios() -> Iterator[Scenario]:
    """The eight, in the paper's order."""
    for name in SCENARIO_NAMES:
        yield paper_scenario(name)


LABVIEW_NAME = "labview_mpc_ekf_cam1_0to30"
"""``mpc_ekf_cam1_0to30`` with the TCP/IP link to LabVIEW in the controller slot."""
LINK_EXTRA_INPUTS = (
    ("estimator", "bias_hat", "link", "bias_hat"),
    ("estimator", "var_theta", "link", "var_theta"),
    ("camera", "frame", "link", "frame"),
)
"""What the estimate message carries beyond the controller's inputs."""


def labview_scenario() -> Scenario:
    """``mpc_ekf_cam1_0to30`` with the MPC on PC 2 behind the link (paper II-D).

    The component ``link`` (:class:`components.labview.LabviewLink`) takes the
    controller's place, connections and ``theta_ref``; it exchanges at the controller's
    communication rate, so a peer stepping the same MPC once per exchange reproduces
    the all-local run.
    """
    local = paper_scenario("mpc_ekf_cam1_0to30")
    ctl = local.component("controller")
    link = "LabviewLink"

    def rename(element: str) -> str:
        return "link" if element == "controller" else element

    connections = tuple(
        ConnectionSpec(
            rename(c.start_element), c.start_connector, rename(c.end_element), c.end_connector
        )
        for c in local.connections
    ) + tuple(ConnectionSpec(*c) for c in LINK_EXTRA_INPUTS)
    used_in = {c.end_connector for c in connections if c.end_element == "link"}
    connectors = tuple(
        ConnectorSpec(p.name, "input", p.kind) for p in LabviewLink.INPUTS if p.name in used_in
    ) + tuple(ConnectorSpec(p.name, "output", p.kind) for p in LabviewLink.OUTPUTS)
    params = LinkParams(rate_hz=float(1 / ctl.step))
    spec = ComponentSpec(
        name="link",
        source=f"resources/{link}.fmu",
        step=ctl.step,
        connectors=connectors,
        parameters=(*_param_values(link, params), ("theta_ref", ctl.parameter("theta_ref"))),
        description=COMPONENTS[link].description,
    )
    recorded = tuple(v.replace("controller.", "link.") for v in local.recorded)
    return dataclasses.replace(
        local,
        name=LABVIEW_NAME,
        description=f"the MPC on PC 2 behind the TCP/IP link; {local.description}",
        components=tuple(spec if c.name == "controller" else c for c in local.components),
        connections=connections,
        recorded=(*recorded, "link.age"),
    )


def generate_sources(dest: Path = SCENARIO_SOURCES) -> list[Path]:
    """(Re)write ``dest/<name>/`` for the eight scenarios and the LabVIEW one; returns the folders."""
    from capsule_cosim.harness.ssp import write_sources

    out = []
    for s in (*all_paper_scenarios(), labview_scenario()):
        write_sources(s, Path(dest) / s.name)
        out.append(Path(dest) / s.name)
    return out


__all__ = [
    "LABVIEW_NAME",
    "SCENARIO_NAMES",
    "EkfParams",
    "MpcParams",
    "all_paper_scenarios",
    "dataclasses",
    "generate_sources",
    "labview_scenario",
    "paper_scenario",
]

"""The paper's eight scenarios, generated from code (one source of parameter values).

``{onoff, mpc_cam30, mpc_cam5, mpc_ekf_cam1} x {0to30, 90to30}`` (paper IV-B), e.g.
``mpc_ekf_cam1_90to30``. Every parameter value comes from
:func:`components.closed_loop.paper_config` (hence from the dataclass defaults of
``components/parameters/``): after a recalibration, ``capsule-cosim build
--regenerate-sources`` rewrites ``ssp_scenarios/<name>/`` and a test checks the
committed sources equal the generated ones.

Communication steps (OSP ``StepSizeHint``):

* plant and drivers: 1 ms (the base step; continuous dynamics);
* IMU, camera and estimator: the gcd of their sample period and their latency
  (:func:`sensor_step`; 20 ms for the 50 Hz IMU and estimator, 1 s for the 1 Hz held
  camera, before the reduction below): they act only at ``k / rate`` and publish at
  ``k / rate + latency``, and by the Gauss-Seidel rule the estimator at ``t`` uses the
  IMU sample of ``t``. The camera holds every ``1 / hold_rate_hz`` the frame acquired
  at that instant when the hold period is a whole number of frame periods; otherwise
  (a held frame acquired between two holds, the 30 fps acquisitions themselves) it
  steps at 1 ms and keeps its own exact k/30 s clock inside a step. A jittered
  delivery (a fault's ``latency_jitter_s``) steps at 1 ms;
* controller: the gcd of its period, the control start and the pre-actuation start
  (50 ms for the 10 Hz MPC with starts at 0.85 s and 1 s; 10 ms for the 100 Hz
  on-off logic), so the pre-actuation window [0.85, 1.0) s and the one-period
  computation delay fall exactly on its communication points; 1 ms with a ramped
  command (``MpcParams.command_ramp``), whose output moves between its instants.

A sampled component whose instants are not whole milliseconds (a 6 Hz MPC, a
jittered control period) steps at the base step and keeps its own exact clock inside
a step. A sensor or estimator, whose outputs are held from its samples, steps at the
gcd of its step and its consumer's where the consumer would otherwise not read its
latest sample: under Gauss-Seidel exchange a consumer with a shorter step reads it
one source step late (the source's output describes the end of its step), and under
Jacobi exchange (libcosim's rule) a value crosses a link only at the multiples of the
lcm of its two ends' steps (a 20 ms estimator read by an 8 Hz MPC at 125 ms would
cross every 500 ms). So every scenario runs as the in-process reference loop, with
every component stepped each millisecond, under Gauss-Seidel exchange, and with one
step of lag per link under Jacobi exchange.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from fractions import Fraction
from pathlib import Path
from typing import Any

from capsule_cosim.components.closed_loop import (
    MANEUVERS,
    STRATEGIES,
    LoopConfig,
    paper_config,
)
from capsule_cosim.components.labview import LabviewLink, LinkParams
from capsule_cosim.components.parameters import EkfParams, MpcParams
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.master import (
    TimeError,
    UserError,
    gcd,
    rate_to_period,
    to_fraction,
)
from capsule_cosim.harness.scenarios.operating_point import (
    own_params,
    retarget_notch,
    with_parameters,
)
from capsule_cosim.harness.ssp import ComponentSpec, ConnectionSpec, ConnectorSpec, Scenario
from capsule_cosim.harness.ssp.model import ParamValue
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

LOOP_ROLES = ("imu", "camera", "estimator", "controller", "driver", "plant")
"""The loop's roles in execution order (sensors, estimator, controller, drivers, plant)."""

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


def _instant(value: float) -> Fraction | None:
    """A component's period, delay or start (s) as an exact time; None where no p/q
    with q <= 1e6 is one (``0.0333333``): no step divides it, and the component
    keeps it on its own clock within the base step."""
    try:
        return to_fraction(value)
    except TimeError:
        return None


def _period(rate_hz: float) -> Fraction | None:
    """The exact period 1/rate (s) of a positive rate, or None (see :func:`_instant`)."""
    try:
        return rate_to_period(rate_hz)
    except TimeError:
        return None


def schedule_step(instants: list[Fraction | None]) -> Fraction:
    """The largest step dividing every instant a sampled component acts at (s), when it
    is a whole number of base steps; else (or when an instant is not an exact time) the
    base step, within which the component keeps its own exact clock."""
    if any(t is None for t in instants):
        return BASE_STEP
    g = gcd([t for t in instants if t is not None])
    return g if g % BASE_STEP == 0 else BASE_STEP


def _jittered(params: Any) -> bool:
    """Are the component's instants drawn at run time (a jittered control period)?"""
    return bool(getattr(params, "jitter_s", 0.0) > 0.0)


def controller_step(params: Any) -> Fraction:
    """gcd of the controller period, its delay, the control start and the pre-actuation
    start (:func:`schedule_step`), s; the base step for a jittered period or a ramped
    command."""
    if _jittered(params):
        return BASE_STEP  # its instants are drawn at run time
    if getattr(params, "command_ramp", 0):
        return BASE_STEP  # its output moves between its instants
    parts = [_period(params.rate_hz)]
    delay = getattr(params, "delay_s", 0.0)
    if delay > 0:
        parts.append(_instant(delay))
    start, duration = _instant(params.control_start_s), _instant(params.preact_duration_s)
    if start is None or duration is None:
        return BASE_STEP
    parts += [t for t in (start, start - duration) if t > 0]
    return schedule_step(parts)


def sensor_step(params: Any) -> Fraction:
    """gcd of a sensor's or estimator's sample period and its latency
    (:func:`schedule_step`), s: the base step where its deliveries are drawn at run time
    (``latency_jitter_s``), or, for a camera, where a held frame is acquired between
    two hold instants (the hold period not a whole number of frame periods)."""
    if getattr(params, "latency_jitter_s", 0.0) > 0.0:
        return BASE_STEP
    hold = getattr(params, "hold_rate_hz", None)
    parts = [_period(params.rate_hz if hold is None else hold)]
    if hold is not None:
        frame = _period(params.frame_rate_hz)
        if parts[0] is None or frame is None or parts[0] % frame != 0:
            return BASE_STEP
    latency = getattr(params, "latency_s", 0.0)
    if latency > 0:
        parts.append(_instant(latency))
    return schedule_step(parts)


HELD_FROM_SAMPLE = ("imu", "camera", "estimator")
"""Roles whose outputs change at their sampling instants, the starts of their steps (a
controller's change at its publication instants, the ends of its steps)."""


def sampling_instants(role: str, params: Any) -> list[Fraction]:
    """What every instant a sampled component reads its inputs at is a multiple of, s:
    its period, and for a controller also its control start (its clock's phase); the
    base step for a jittered controller, whose instants are drawn at run time."""
    if _jittered(params):
        return [BASE_STEP]
    period = _period(params.rate_hz)
    start = _instant(params.control_start_s) if role == "controller" else BASE_STEP
    if period is None or start is None:
        return [BASE_STEP]
    return [period, start] if role == "controller" else [period]


def fresh_source_step(source: Fraction, consumer: Fraction, instants: list[Fraction]) -> Fraction:
    """The step of a source held from its samples (s), reduced to its gcd with its
    ``consumer``'s step unless every sampling instant of the consumer (multiples of
    ``instants``) reads the source's latest sample: under Gauss-Seidel exchange the
    source's step must not outlast the consumer's (its output describes the end of its
    step), under Jacobi exchange the lcm of the two steps, at whose multiples the value
    crosses the link, must divide the instants."""
    cross = source * consumer / gcd([source, consumer])
    if source <= consumer and all(t % cross == 0 for t in instants):
        return source
    return gcd([source, consumer])


def communication_steps(roles: dict[str, Any]) -> dict[str, Fraction]:
    """The communication step of each role of the loop (s); see the module docstring."""
    steps: dict[str, Fraction] = {}
    for role, params in roles.items():
        if role in ("plant", "driver"):
            steps[role] = BASE_STEP
        elif role == "controller":
            steps[role] = controller_step(params)
        else:
            steps[role] = sensor_step(params)
    changed = True
    while changed:  # steps only shrink, to whole base steps: this ends
        changed = False
        for src, _, dst, _ in CONNECTIONS:
            if src not in HELD_FROM_SAMPLE:
                continue  # a continuous source, or a controller publishing at its step's end
            instants = sampling_instants(dst, roles[dst])
            new = fresh_source_step(steps[src], steps[dst], instants)
            if new != steps[src]:
                steps[src], changed = new, True
    return steps


SCHEDULE_PARAMETERS = frozenset(
    {
        "rate_hz",
        "hold_rate_hz",
        "frame_rate_hz",
        "latency_s",
        "latency_jitter_s",
        "control_start_s",
        "preact_duration_s",
        "delay_s",
        "jitter_s",
        "command_ramp",
    }
)
"""Parameters the communication steps follow: those :func:`controller_step`,
:func:`sensor_step` and :func:`sampling_instants` read."""


def with_start_values(
    scenario: Scenario, values: Mapping[str, Mapping[str, ParamValue]]
) -> Scenario:
    """``scenario`` with start values replaced or added, ``values[component][variable]``,
    and, when one of them is a rate or a schedule instant (:data:`SCHEDULE_PARAMETERS`),
    the communication steps that follow from them (:func:`rederive_steps`)."""
    components = tuple(
        with_parameters(c, values[c.name]) if c.name in values else c for c in scenario.components
    )
    changed = dataclasses.replace(scenario, components=components)
    if "theta_ref" in values.get("controller", {}) and "notch_hz" not in values.get(
        "estimator", {}
    ):
        changed = retarget_notch(changed)  # the notch follows the target
    if any(var in SCHEDULE_PARAMETERS for v in values.values() for var in v):
        return rederive_steps(changed)  # the steps follow the rates
    return changed


def check_sample_rate(where: str, rate: float) -> None:
    """Raise UserError, naming ``where``, if ``rate`` (Hz) samples more than once per
    base step: only the latest sample of a base step reaches a consumer."""
    if rate * BASE_STEP > 1:
        raise UserError(
            f"{where} = {rate:g} Hz samples more than once per base step of "
            f"{float(BASE_STEP):g} s (at most {float(1 / BASE_STEP):g} Hz)"
        )


def check_mpc_rate(where: str, params: MpcParams) -> None:
    """Raise UserError, naming ``where``, if the design's horizon, stated per 0.1 s, is
    out of its range in steps at ``params.rate_hz`` (:meth:`MpcParams.per_step`)."""
    try:
        params.per_step()
    except ValueError as exc:
        raise UserError(f"{where} = {params.rate_hz:g} Hz: {exc}") from None


def check_rates(roles: Mapping[str, Any]) -> None:
    """Raise UserError, naming the component and the rate, for a rate of the loop's
    ``roles`` (role -> parameters) that a run refuses: one sampling more than once per
    base step (:func:`check_sample_rate`), an MPC whose horizon does not fit its rate
    (:func:`check_mpc_rate`)."""
    for role, params in roles.items():
        for f in dataclasses.fields(params):
            if f.name.endswith("rate_hz"):
                check_sample_rate(f"component {role}: {f.name}", getattr(params, f.name))
    if isinstance(roles.get("controller"), MpcParams):
        check_mpc_rate("component controller: rate_hz", roles["controller"])


def rederive_steps(scenario: Scenario) -> Scenario:
    """``scenario`` with the steps :func:`communication_steps` gives its parameters, when
    it is the loop of this package's components in their own slots; else unchanged (a
    model swapped in, or another layout, keeps the steps its scenario states).

    A run that changes a rate (``--param controller.rate_hz=6``) thus steps as the
    scenario generated with that rate would.
    """
    roles: dict[str, Any] = {}
    for c in scenario.components:
        params = own_params(c)
        if params is None:
            return scenario
        roles[c.name] = params
    if set(roles) != set(LOOP_ROLES):
        return scenario
    check_rates(roles)
    steps = communication_steps(roles)
    components = tuple(dataclasses.replace(c, step=steps[c.name]) for c in scenario.components)
    base = gcd([BASE_STEP, *(c.step for c in components)])
    return dataclasses.replace(scenario, components=components, base_step=base)


def scenario_from_config(name: str, cfg: LoopConfig, description: str) -> Scenario:
    """A scenario of the six-component loop with the parameters of ``cfg``.

    Raises
    ------
    UserError
        A rate that a run of the scenario would refuse (:func:`check_rates`).
    """
    # execution order, see capsule_cosim.harness.master.execution
    roles: dict[str, Any] = {role: getattr(cfg, role) for role in LOOP_ROLES}
    check_rates(roles)  # the rates a run of the scenario would refuse
    used_in = {(d, v) for _, _, d, v in CONNECTIONS}
    used_out = {(s, v) for s, v, _, _ in CONNECTIONS}
    steps = communication_steps(roles)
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
        step = steps[role]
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
    """``mpc_ekf_cam1_0to30`` with the MPC on PC 2 behind the link (paper II-E).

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
    start = ctl.parameter("control_start_s")
    params = LinkParams(rate_hz=float(1 / ctl.step), control_start_s=float(start))  # type: ignore[arg-type]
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

"""The operating point of a scenario's loop: its components' own parameters, and the
estimator's notch at the pitch mode of the controller's target.

The notch (``FeedbackFilterParams.notch_hz``) rejects the pitch mode at the target
(``docs/calibration.md``); the mode moves with the target, so the notch follows it:
a start value of ``theta_ref`` given for a run (:func:`retarget_notch`), and each
reference step of a timed event (:func:`notch_events`, the notch being tunable).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from capsule_cosim.components.actuation import PITCH_RANGE_DEG
from capsule_cosim.components.closed_loop import operating_mode_hz
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.native.codegen import NATIVE_MODELS
from capsule_cosim.harness.master import TimedEvent, UserError
from capsule_cosim.harness.ssp import ComponentSpec, Scenario
from capsule_cosim.harness.ssp.model import ParamValue


def _notched(scenario: Scenario) -> tuple[ComponentSpec, Any, ComponentSpec] | None:
    """(controller, its parameters, estimator) when both are this package's components
    in their own slots and the estimator's notch is on; else None (a model swapped in
    keeps what its scenario states)."""
    by_role = {c.name: c for c in scenario.components}
    controller, estimator = by_role.get("controller"), by_role.get("estimator")
    if controller is None or estimator is None:
        return None
    ctl, est = own_params(controller), own_params(estimator)
    if ctl is None or est is None or not getattr(est, "notch_hz", 0.0) > 0.0:
        return None
    return controller, ctl, estimator


def _mode_hz(ctl: Any, theta_ref: float) -> float | None:
    """The notch for the target ``theta_ref`` (rad); None beyond the table (the
    controller refuses such a target itself)."""
    lo, hi = (math.radians(d) for d in PITCH_RANGE_DEG)
    if not lo <= theta_ref <= hi:
        return None
    return operating_mode_hz(ctl, theta_ref)


def retarget_notch(scenario: Scenario) -> Scenario:
    """``scenario`` with the estimator's notch at the pitch mode of the controller's
    ``theta_ref`` (:func:`components.closed_loop.operating_mode_hz`), as
    :func:`components.closed_loop.retarget` sets it, when the controller and the
    estimator are this package's components in their own slots and the notch is on;
    else unchanged (a model swapped in keeps what its scenario states).

    A run that changes the target (``--param controller.theta_ref=0.1745``) thus
    filters as the scenario generated for that target would.
    """
    found = _notched(scenario)
    theta_ref = None if found is None else found[0].parameter("theta_ref")
    if found is None or theta_ref is None:
        return scenario
    _, ctl, estimator = found
    notch = _mode_hz(ctl, float(theta_ref))
    if notch is None:
        return scenario
    updated = with_parameters(estimator, {"notch_hz": notch})
    components = tuple(updated if c is estimator else c for c in scenario.components)
    return dataclasses.replace(scenario, components=components)


def is_reference_step(event: TimedEvent, controller: str) -> bool:
    """Is ``event`` a reference step of the component ``controller``: a 'set' of its
    ``theta_ref`` (an unconnected input: the one action it takes) with a value?"""
    return (
        event.variable == f"{controller}.theta_ref"
        and event.action == "set"
        and event.value is not None
    )


def notch_events(scenario: Scenario) -> tuple[TimedEvent, ...]:
    """The scenario's timed events, with the estimator's notch moved to the new target's
    pitch mode at each reference step (a 'set' of ``controller.theta_ref``), as
    :func:`retarget_notch` places it for a start value.

    Unchanged where :func:`retarget_notch` would leave the start value, and where the
    scenario times the notch itself (an event on ``estimator.notch_hz``).
    """
    events = scenario.events
    found = _notched(scenario)
    if found is None or any(e.variable == f"{found[2].name}.notch_hz" for e in events):
        return events
    controller, ctl, estimator = found
    out: list[TimedEvent] = []
    for e in events:
        out.append(e)
        if is_reference_step(e, controller.name):
            notch = _mode_hz(ctl, float(e.value))
            if notch is not None:
                out.append(TimedEvent(e.time, f"{estimator.name}.notch_hz", "set", notch))
    return tuple(out)


def with_parameters(c: ComponentSpec, values: Mapping[str, ParamValue]) -> ComponentSpec:
    """``c`` with the start values ``values`` replaced or added."""
    return dataclasses.replace(c, parameters=tuple({**dict(c.parameters), **values}.items()))


def own_params(c: ComponentSpec) -> Any | None:
    """The parameters of ``c`` when it is this package's component in its own slot
    (its FMU's model's role is the component's name; a native FMU counts as its Python
    twin, whose variables and behaviour it has); else None."""
    stem = Path(c.source).stem
    native = NATIVE_MODELS.get(stem)
    ct = COMPONENTS.get(native.component if native is not None else stem)
    if ct is None or ct.role != c.name:
        return None
    fields = {f.name for f in dataclasses.fields(ct.params)}
    try:
        return ct.params(**{k: v for k, v in c.parameters if k in fields})
    except ValueError as exc:  # a value out of its declared range
        raise UserError(f"component {c.name}: {exc}") from None

"""Parameter overrides for one run: ``component.variable=value``, checked like ``.ssv`` values.

``capsule-cosim run SCENARIO --param link.port=50123`` changes a start value of a loaded
scenario without touching its files. An override names a component of the scenario and
one of its model's variables that an ``.ssv`` may set (a parameter or an unconnected
input, not an output); the value must parse as the variable's type (Real: a finite
number; Integer: an integer within 32 bits; Boolean: true/false/1/0; String: as
given) and lie within the variable's declared ``min``/``max``, as an ``.ssv`` value
must; what the component itself refuses is refused when it is set up.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.catalogue import with_start_values
from capsule_cosim.harness.ssp import LoadedScenario
from capsule_cosim.harness.ssp.model import ParamValue, TypedValueError, parse_typed


@dataclasses.dataclass(frozen=True)
class Override:
    """One parsed override.

    Attributes
    ----------
    component, variable : str
        Where the value goes.
    value : float, int, bool or str
        The value, of the variable's type.
    text : str
        The override as given (used in messages).
    """

    component: str
    variable: str
    value: ParamValue
    text: str


def _typed(text: str, value: str, kind: str) -> ParamValue:
    """``value`` parsed as an FMI ``kind``; UserError naming the override if it does not."""
    if kind not in ("Real", "Integer", "Enumeration", "Boolean"):
        return value
    v = value.strip()
    try:
        return parse_typed(v, kind)
    except TypedValueError as exc:
        shown = {"finite": f"value {v}", "range": v}.get(exc.reason, repr(v))
        raise UserError(f"--param {text}: {shown} {exc}") from None


def parse_overrides(loaded: LoadedScenario, items: Sequence[str]) -> list[Override]:
    """Parse and check ``component.variable=value`` strings against a loaded scenario.

    Parameters
    ----------
    loaded : LoadedScenario
        The scenario the overrides apply to (its components and their variables).
    items : sequence of str
        Overrides as given on the command line.

    Returns
    -------
    list of Override
        In the order given (a later one for the same variable wins).

    Raises
    ------
    UserError
        Malformed text, unknown component or variable, an output, or a value that is
        not of the variable's type or outside its declared range; the message names the
        override.
    """
    out = []
    components = [c.name for c in loaded.scenario.components]
    for text in items:
        target, eq, value = text.partition("=")
        component, dot, variable = target.strip().partition(".")
        if not eq or not dot or not component or not variable:
            raise UserError(f"--param {text}: expected component.variable=value")
        if component not in loaded.variables:
            raise UserError(
                f"--param {text}: scenario {loaded.scenario.name} has no component "
                f"{component!r} (components: {', '.join(components)})"
            )
        variables = loaded.variables[component]
        model = loaded.scenario.component(component).model
        if variable not in variables:
            raise UserError(
                f"--param {text}: component {component} ({model}) has no variable {variable!r}"
            )
        var = variables[variable]
        if var.causality == "output":
            raise UserError(
                f"--param {text}: {component}.{variable} is an output and cannot be given a value"
            )
        source = next(
            (
                f"{c.start_element}.{c.start_connector}"
                for c in loaded.scenario.connections
                if (c.end_element, c.end_connector) == (component, variable)
            ),
            None,
        )
        if source is not None:
            raise UserError(
                f"--param {text}: {component}.{variable} is an input connected from "
                f"{source}, which sets it at every step"
            )
        typed = _typed(text, value, var.type)
        if isinstance(typed, (int, float)) and not isinstance(typed, bool):
            reason = var.range_error(float(typed))
            if reason is not None:
                raise UserError(
                    f"--param {text}: value {value.strip()} is {reason} declared for "
                    f"{component}.{variable}"
                )
        out.append(Override(component, variable, typed, text))
    return out


def apply_overrides(loaded: LoadedScenario, items: Sequence[str]) -> LoadedScenario:
    """Set the start values of ``items`` in ``loaded`` (in place) and return it.

    Parameters
    ----------
    loaded : LoadedScenario
        A checked scenario; its :attr:`~LoadedScenario.scenario` is replaced by one with
        the new start values (each replaces the ``.ssv`` value or is added to it) and,
        when a rate or a schedule instant changes, the communication steps that follow
        from them (:func:`capsule_cosim.harness.scenarios.catalogue.rederive_steps`).
    items : sequence of str
        ``component.variable=value`` strings (see :func:`parse_overrides`).

    Returns
    -------
    LoadedScenario
        ``loaded``.
    """
    overrides = parse_overrides(loaded, items)
    if not overrides:
        return loaded
    values: dict[str, dict[str, ParamValue]] = {}
    for o in overrides:
        values.setdefault(o.component, {})[o.variable] = o.value
    loaded.scenario = with_start_values(loaded.scenario, values)
    return loaded

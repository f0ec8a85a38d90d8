"""Sources that state a derivation or a figure state the one the code computes.

A parameter's source is printed in the report's tables and is the reader's only way
to check a value: the figures it names are recomputed here from what it names.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
from scipy.integrate import solve_ivp

from capsule_cosim.components.dynamics import PitchModel, pitch_rhs
from capsule_cosim.components.geometry import MU0, CoilGeometry
from capsule_cosim.components.parameters import (
    DIAGONAL,
    DriverParams,
    MpcParams,
    PlantParams,
)
from capsule_cosim.components.plant import Plant


def _source(cls: type, name: str) -> str:
    return next(str(f.metadata["source"]) for f in dataclasses.fields(cls) if f.name == name)


def _default(cls: type, name: str) -> object:
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def test_the_rest_rate_source_states_its_ratio_to_the_reference_rate() -> None:
    p = MpcParams()
    source = _source(MpcParams, "rest_rate")
    ratio = p.rest_rate / p.ref_rate
    assert f"{math.degrees(p.rest_rate):.1f} deg/s" in source
    assert f"about {ratio:.1f} of the {math.degrees(p.ref_rate):.0f} deg/s" in source


def test_the_coil_resistance_source_states_the_winding_figure_it_rounds() -> None:
    r = CoilGeometry().resistance()
    assert round(r, 1) == DriverParams.coil_r
    assert f"{r:.3f} ohm, rounded" in _source(DriverParams, "coil_r")


def test_the_coil_inductance_source_states_the_figure_of_its_formula() -> None:
    c = CoilGeometry()
    mean_d = (c.bobbin_inner_diameter + c.bobbin_outer_diameter) / 2
    inductance = MU0 * 10.0 * c.turns**2 * math.pi * mean_d**2 / 4 / c.bobbin_length
    source = _source(DriverParams, "coil_l")
    assert f"= {inductance:.3f} H" in source
    assert f"pi ({mean_d * 1e3:.0f} mm)^2 / 4" in source
    assert f"L/R = {DriverParams.coil_l / DriverParams.coil_r * 1e3:.1f} ms" in source


def test_the_plant_substep_source_states_its_integration_error() -> None:
    """The error figure of ``PlantParams.substep_s`` is the one tests/test_plant.py measures."""
    model = PitchModel.from_params(PlantParams())
    theta_r = math.radians(30.0)
    cur = tuple(d * model.equilibrium_current(theta_r) for d in DIAGONAL)
    theta0 = math.radians(20.0)
    plant = Plant(PlantParams(theta0=theta0), model=model)
    for k, name in enumerate(("i1", "i2", "i3", "i4")):
        plant.u[name] = cur[k]
    traj = [plant.theta]
    for k in range(10000):
        plant.do_step(k * 1e-3, 1e-3)
        traj.append(plant.theta)
    ref = solve_ivp(
        lambda t, x: pitch_rhs(t, (x[0], x[1]), cur, model),
        (0.0, 10.0),
        [theta0, 0.0],
        method="DOP853",
        rtol=1e-13,
        atol=1e-14,
        t_eval=np.linspace(0.0, 10.0, 10001),
    )
    err_deg = float(np.degrees(np.max(np.abs(np.array(traj) - ref.y[0]))))
    stated = re.match(r"derived: ([0-9.e-]+) deg max error", _source(PlantParams, "substep_s"))
    assert stated is not None
    assert float(stated.group(1)) / 1.5 < err_deg < float(stated.group(1)) * 1.5


def test_the_link_rate_defaults_to_the_mpc_rate_from_its_home() -> None:
    from capsule_cosim.components.labview import LinkParams

    assert _default(LinkParams, "rate_hz") is MpcParams.rate_hz
    assert _source(LinkParams, "rate_hz").startswith("= MpcParams.rate_hz")

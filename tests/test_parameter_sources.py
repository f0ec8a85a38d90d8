"""Sources that state a derivation or a figure state the one the code computes.

A parameter's source is printed in the report's tables and is the reader's only way
to check a value: the figures it names are recomputed here from what it names.
"""

from __future__ import annotations

import dataclasses
import math

from capsule_cosim.components.geometry import MU0, CoilGeometry
from capsule_cosim.components.parameters import (
    DriverParams,
    MpcParams,
)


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


def test_the_link_rate_defaults_to_the_mpc_rate_from_its_home() -> None:
    from capsule_cosim.components.labview import LinkParams

    assert _default(LinkParams, "rate_hz") is MpcParams.rate_hz
    assert _source(LinkParams, "rate_hz").startswith("= MpcParams.rate_hz")

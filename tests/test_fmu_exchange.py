"""The adapter's exchange path against pythonfmu's own getters and setters.

:class:`capsule_cosim.fmus.capsule_fmu_adapter.BlockSlave` resolves a list of value
references that are all outputs (a get) or all inputs (a set) of one type to port
names once, and moves the values in one pass. Each slave class is driven here in
process, without an FMU, and every result is compared with what pythonfmu's
``Fmi2Slave`` methods give for the same call.
"""

from __future__ import annotations

import importlib

import pytest
from pythonfmu import Fmi2Slave
from pythonfmu.enums import Fmi2Causality
from pythonfmu.variables import Integer, Real

from capsule_cosim.harness.fmu.build import SCRIPTS

MODELS = sorted(m for m in SCRIPTS if m != "LabviewLink")
"""Every slave class that steps on its own (the link needs its peer)."""


def slave(model: str) -> Fmi2Slave:
    module = importlib.import_module(f"capsule_cosim.fmus.{SCRIPTS[model]}")
    s = getattr(module, model)(instance_name="exchange")
    s.exit_initialization_mode()
    assert s.failed is None
    return s


def refs(s: Fmi2Slave, var_type: type, causality: Fmi2Causality) -> list[int]:
    return [vr for vr, v in s.vars.items() if type(v) is var_type and v.causality == causality]


@pytest.mark.parametrize("model", MODELS)
def test_gets_and_sets_equal_pythonfmus_after_steps(model: str) -> None:
    s = slave(model)
    ins_real = refs(s, Real, Fmi2Causality.input)
    ins_int = refs(s, Integer, Fmi2Causality.input)
    outs_real = refs(s, Real, Fmi2Causality.output)
    outs_int = refs(s, Integer, Fmi2Causality.output)
    assert outs_real
    for k in range(1, 40):
        values = [0.01 * k * (j + 1) for j in range(len(ins_real))]
        s.set_real(ins_real, values)
        s.set_integer(ins_int, [k // 3] * len(ins_int))
        # What the fast setters stored is what pythonfmu's getters read back.
        assert Fmi2Slave.get_real(s, ins_real) == values
        assert Fmi2Slave.get_integer(s, ins_int) == [k // 3] * len(ins_int)
        assert s.do_step(0.02 * (k - 1), 0.02)
        for vrs in (outs_real, outs_real[::-1], outs_real[:1]):
            got = s.get_real(vrs)
            assert type(got) is list
            assert got == Fmi2Slave.get_real(s, vrs)
            assert all(type(v) is float for v in got)
        got_int = s.get_integer(outs_int)
        assert got_int == Fmi2Slave.get_integer(s, outs_int)
        assert all(type(v) is int for v in got_int)
    assert s.get_real([]) == []


def test_other_lists_take_pythonfmus_path_with_its_errors() -> None:
    s = slave("CapsulePlant")
    params = refs(s, Real, Fmi2Causality.parameter)
    outs = refs(s, Real, Fmi2Causality.output)
    ins = refs(s, Real, Fmi2Causality.input)
    # Parameters and a list mixing an output with a parameter are read as pythonfmu reads them.
    assert s.get_real(params) == Fmi2Slave.get_real(s, params)
    assert s.get_real([outs[0], params[0]]) == Fmi2Slave.get_real(s, [outs[0], params[0]])
    # Inputs read back through get_real are pythonfmu's too.
    s.set_real(ins, [0.5] * len(ins))
    assert s.get_real(ins) == [0.5] * len(ins)
    # A Real read as Integer is pythonfmu's TypeError, naming the value reference.
    with pytest.raises(TypeError, match=f"valueReference={outs[0]} is not of type Integer"):
        s.get_integer([outs[0]])
    # Setting an output (no setter) fails as pythonfmu fails, and changes nothing.
    before = s.get_real(outs)
    with pytest.raises(TypeError):
        s.set_real([outs[0]], [1.0])
    assert s.get_real(outs) == before
    # An unknown value reference is pythonfmu's KeyError.
    with pytest.raises(KeyError):
        s.get_real([*outs, max(s.vars) + 1])

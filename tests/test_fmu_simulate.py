"""FMUs against the plain Blocks, under fmpy and libcosim; sample clocks; FMU state."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fmpy import read_model_description, simulate_fmu
from test_fmu_support import NEEDS_PEER, FmuRun, built_fmus, input_signal

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.build import SCRIPTS

H = 1e-3


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - set(NEEDS_PEER)))
def test_simulates_alone_with_default_experiment(fmus: dict[str, Path], name: str) -> None:
    md = read_model_description(str(fmus[name]))
    result = simulate_fmu(str(fmus[name]))
    assert result["time"][-1] == pytest.approx(float(md.defaultExperiment.stopTime))
    for out in (v.name for v in md.modelVariables if v.causality == "output"):
        assert all(math.isfinite(x) for x in result[out])


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - set(NEEDS_PEER)))
def test_fmu_equals_plain_block(fmus: dict[str, Path], name: str) -> None:
    """Same inputs through fmpy's FMU2Slave and through the Block: equal to 1e-12."""
    stop = 1.6 if COMPONENTS[name].role == "controller" else 0.5
    block = COMPONENTS[name].make()
    run = FmuRun(fmus[name])
    try:
        n = round(stop / H)
        for k in range(n):
            t = k * H
            for p in block.INPUTS:
                value = input_signal(p.name, t)
                block.u[p.name] = value
                run.set(p.name, value)
            block.do_step(t, H)
            assert run.step(t, H) == 0
            got = run.outputs()
            for out, value in block.y.items():
                assert got[out] == pytest.approx(value, abs=1e-12, rel=0), (out, t)
    finally:
        run.close()


SAMPLED = {"Imu": "rate_hz", "Camera": "hold_rate_hz", "Ekf": "rate_hz", "MpcController": "rate_hz"}


@pytest.mark.parametrize("name", sorted(SAMPLED))
def test_same_samples_at_1ms_and_own_period(fmus: dict[str, Path], name: str) -> None:
    """Stepped every 1 ms or once per own period: the same sample sequence."""
    rate = getattr(COMPONENTS[name].make().params, SAMPLED[name])  # type: ignore[attr-defined]
    period = 1.0 / rate
    stop = 2.5 if name == "MpcController" else 1.0
    n_coarse = math.floor(stop / period + 1e-9)

    def held(t: float, p: str) -> float:  # inputs constant over each own period
        return input_signal(p, math.floor(t / period + 1e-9) * period)

    def sequence(h: float | None) -> list[tuple[float, ...]]:
        run = FmuRun(fmus[name])
        seq: list[tuple[float, ...]] = [tuple(run.outputs().values())]
        try:
            for k in range(n_coarse):
                t0, t1 = k * period, (k + 1) * period
                fine = [t0] if h is None else [t0 + j * h for j in range(round(period / h))]
                if h is not None and not math.isclose(period / h, round(period / h)):
                    fine = [t0 + j * h for j in range(math.ceil((t1 - t0) / h))]
                for i, t in enumerate(fine):
                    end = fine[i + 1] if i + 1 < len(fine) else t1
                    for p in run.names("input"):
                        run.set(p, held(t, p))
                    assert run.step(t, end - t) == 0
                    out = tuple(run.outputs().values())
                    if not seq or seq[-1] != out:
                        seq.append(out)
        finally:
            run.close()
        return seq

    fast, slow = sequence(H), sequence(None)
    assert len(fast) > 3
    assert fast == slow


@pytest.mark.parametrize("name", ["Ekf", "Camera", "Imu", "CapsulePlant"])
def test_fmu_state_includes_internal_state(fmus: dict[str, Path], name: str) -> None:
    """getFMUstate/setFMUstate restore the internal state (EKF covariance, RNG, ...)."""
    run = FmuRun(fmus[name])
    try:

        def advance(t0: float, n: int) -> list[list[float]]:
            rows = []
            for k in range(n):
                t = t0 + k * H
                for p in run.names("input"):
                    run.set(p, input_signal(p, t))
                assert run.step(t, H) == 0
                rows.append(list(run.outputs().values()))
            return rows

        advance(0.0, 300)
        state = run.fmu.getFMUstate()
        first = advance(0.3, 300)
        run.fmu.setFMUstate(state)
        second = advance(0.3, 300)
        run.fmu.setFMUstate(state)
        third = advance(0.3, 300)
        run.fmu.freeFMUstate(state)
        assert first == second == third
    finally:
        run.close()


def _libcosim_run(path: Path, inputs: dict[str, float], n: int) -> dict[str, float]:
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=round(H * 1e9))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name="dut"))
    variables = {v.name.decode(): v for v in ex.slave_variables(idx)}
    for name, value in inputs.items():
        v = variables[name]
        if v.type == CosimVariableType.INTEGER.value:
            ex.integer_initial_value(idx, v.reference, int(value))
        else:
            ex.real_initial_value(idx, v.reference, float(value))
    assert ex.step(n)
    out: dict[str, float] = {}
    for name, v in variables.items():
        if v.causality != 2:  # CosimVariableCausality.OUTPUT
            continue
        if v.type == CosimVariableType.INTEGER.value:
            out[name] = float(obs.last_integer_values(idx, [v.reference])[0])
        else:
            out[name] = obs.last_real_values(idx, [v.reference])[0]
    del ex
    return out


@pytest.mark.parametrize("name", sorted(set(SCRIPTS) - set(NEEDS_PEER)))
def test_libcosim_matches_fmpy(fmus: dict[str, Path], name: str) -> None:
    """libcosim loads, initializes and steps every FMU with the same outputs as fmpy."""
    n = 1300 if COMPONENTS[name].role == "controller" else 300
    block_inputs = COMPONENTS[name].block.INPUTS
    inputs = {p.name: input_signal(p.name, 0.25) for p in block_inputs}
    cosim = _libcosim_run(fmus[name], inputs, n)
    run = FmuRun(fmus[name])
    try:
        for p, value in inputs.items():
            run.set(p, value)
        for k in range(n):
            assert run.step(k * H, H) == 0
        ref = run.outputs()
    finally:
        run.close()
    assert set(cosim) == set(ref)
    for out, value in ref.items():
        assert cosim[out] == pytest.approx(value, abs=1e-12, rel=0), out

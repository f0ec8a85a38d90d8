"""Sweep specs: parsing, checking against the scenarios, expansion into cells, variants."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from capsule_cosim.components.closed_loop import operating_mode_hz
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.ssp import load_scenario, write_sources
from capsule_cosim.harness.sweep import expand, load_spec, prepare_bases, spec_from_dict
from capsule_cosim.harness.sweep.cells import columns
from capsule_cosim.harness.sweep.spec import SEED_AXIS
from capsule_cosim.harness.sweep.values import Scaled
from capsule_cosim.harness.sweep.worker import generated_variant, override

ROOT = Path(__file__).resolve().parents[1]
NAME = "mpc_cam30_0to30"


def spec_file(tmp_path: Path, body: str, head: str = f'scenario = "{NAME}"\n') -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(head + 'backend = "inprocess"\n' + body)
    return path


def values(axis: object) -> list[object]:
    return [dict(p.values) for p in axis.points]  # type: ignore[attr-defined]


def test_axes_lists_ranges_random_cases_and_seeds(tmp_path: Path) -> None:
    spec = load_spec(
        spec_file(
            tmp_path,
            """
stop_time = 1.5
[[axes]]
parameter = "controller.rate_hz"
values = [8.0, 10.0]
[[axes]]
parameter = "camera.hold_rate_hz"
range = { start = 1.0, stop = 2.0, step = 0.25 }
[[axes]]
parameter = "estimator.window"
range = { start = 2, stop = 6, num = 3 }
[[axes]]
name = "tol"
parameters = ["plant.alpha", "driver.tau_c"]
random = { low = 0.8, high = 1.2, samples = 3, seed = 5, relative = true }
[seeds]
count = 4
seed = 9
""",
        )
    )
    names = [a.name for a in spec.axes]
    assert names == [
        "scenario",
        "controller.rate_hz",
        "camera.hold_rate_hz",
        "estimator.window",
        "tol",
        SEED_AXIS,
    ]
    assert spec.stop_time == Fraction(3, 2)
    assert values(spec.axes[2]) == [{"camera.hold_rate_hz": v} for v in (1.0, 1.25, 1.5, 1.75, 2.0)]
    assert values(spec.axes[3]) == [{"estimator.window": v} for v in (2, 4, 6)]
    draws = np.random.default_rng(5).uniform(0.8, 1.2, size=(3, 2))
    tol = spec.axes[4]
    assert tol.labelled and [p.label for p in tol.points] == [0, 1, 2]
    assert [tuple(v.factor for _, v in p.values) for p in tol.points] == [tuple(r) for r in draws]
    seeds = spec.seeds
    assert seeds is not None and seeds.targets == ("imu.seed", "camera.seed")
    drawn = np.random.default_rng(9).integers(0, 2**31 - 1, size=(4, 2))
    assert [tuple(v for _, v in p.values) for p in seeds.points] == [tuple(r) for r in drawn]
    assert spec.cell_count() == 1 * 2 * 5 * 3 * 3 * 4


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("colour = 1\n", "unknown key 'colour'"),
        ('metrics = ["speed"]\n', "unknown metric 'speed'"),
        ('exchange = "random"\n', "exchange 'random': expected one of gauss-seidel, jacobi"),
        ("stop_time = -1\n", "stop_time: -1 s is not positive"),
        ('[[axes]]\nparameter = "plant"\nvalues = [1]\n', "'plant': expected component.variable"),
        (
            '[[axes]]\nparameter = "plant.alpha"\nvalues = [1]\nrange = {start = 0, stop = 1, num = 2}\n',
            "axes[0] (plant.alpha): give exactly one of values, range or random",
        ),
        ('[[axes]]\nparameter = "plant.alpha"\nvalues = [1, 1]\n', "a value is listed twice"),
        (
            '[[axes]]\nparameter = "plant.alpha"\nrandom = {low = 0, high = 1, samples = 2}\n',
            "seed None must be a non-negative integer (it is required)",
        ),
        (
            '[[axes]]\nparameters = ["plant.alpha", "plant.c_theta"]\nvalues = [[1]]\n',
            "an axis of several parameters needs a name",
        ),
        (
            '[[axes]]\nparameter = "imu.seed"\nvalues = [1]\n[seeds]\ncount = 2\nseed = 1\n',
            "imu.seed is set by both 'imu.seed' and axis 'seed'",
        ),
        ("[seeds]\nvalues = [[1, -2]]\n", "seeds must be non-negative integers"),
        # counts far beyond the cells accepted: refused before the values are made (not
        # by the terabytes numpy would ask for)
        (
            '[[axes]]\nparameter = "plant.alpha"\nrange = {start = 1, stop = 2, num = 100000000000}\n',
            "range: num 100000000000: at most 1000000 values",
        ),
        (
            '[[axes]]\nparameter = "plant.alpha"\n'
            "random = {low = 0, high = 1, samples = 100000000000, seed = 1}\n",
            "random: samples 100000000000: at most 1000000 values",
        ),
        ("[seeds]\ncount = 100000000000\nseed = 1\n", "seeds: count 100000000000: at most"),
        ('[figures]\nheatmap = ["plant.alpha", "plant.c_theta"]\n', "is not a one-parameter axis"),
    ],
)
def test_bad_spec_entries_name_what_is_wrong(tmp_path: Path, body: str, needle: str) -> None:
    path = spec_file(tmp_path, body)
    with pytest.raises(UserError, match=re.escape(needle)) as info:
        load_spec(path)
    assert str(info.value).startswith(f"file {path}")


def test_a_spec_needs_a_scenario(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no scenario"):
        load_spec(spec_file(tmp_path, '[[axes]]\nparameter = "plant.alpha"\nvalues = [1]\n', ""))


def test_cells_are_the_product_with_typed_keyed_values(tmp_path: Path) -> None:
    spec = load_spec(
        spec_file(
            tmp_path,
            """
[[axes]]
parameter = "controller.rate_hz"
values = [8, 10]
[[axes]]
name = "tol"
parameters = ["plant.alpha"]
values = [[0.9], [1.1]]
[seeds]
values = [[1, 2], [3, 7]]
""",
        )
    )
    bases = prepare_bases(spec, log=lambda _: None)
    cells = expand(spec, bases)
    assert len(cells) == 8 and len({c.key for c in cells}) == 8
    first = cells[0]
    assert first.mode == "generate" and first.scenario == NAME
    assert first.values == (
        ("controller.rate_hz", 8.0),
        ("plant.alpha", 0.9),
        ("imu.seed", 1),
        ("camera.seed", 2),
    )
    assert isinstance(first.values[0][1], float) and isinstance(first.values[2][1], int)
    assert first.labels == (("tol", 0), (SEED_AXIS, 0))
    assert [c.key for c in expand(spec, bases)] == [c.key for c in cells]  # stable
    cols = dict(columns(spec, bases))
    assert cols["controller.rate_hz"] == "float64" and cols["imu.seed"] == "int64"
    assert cols["tol"] == "int64" and cols["settled"] == "bool" and cols["error"] == "string"


def test_any_scenario_name_run_knows_is_a_sweeps_scenario(tmp_path: Path) -> None:
    head = 'scenario = "fault_imu_freeze_ekf"\n'
    spec = load_spec(
        spec_file(tmp_path, '[[axes]]\nparameter = "plant.alpha"\nvalues = [1.0]\n', head)
    )
    bases = prepare_bases(spec, log=lambda _: None)
    cell = expand(spec, bases)[0]
    assert cell.scenario == "fault_imu_freeze_ekf" and cell.mode == "override"


def test_a_name_beside_a_folder_spelt_the_same_is_the_name(tmp_path: Path) -> None:
    # A folder of that name beside the spec (a run's --out) leaves the name a name, as
    # `run` does: the same spec sweeps the same scenario wherever it is kept.
    (tmp_path / NAME).mkdir()
    (tmp_path / NAME / "results.csv").write_text("time\n")
    body = '[[axes]]\nparameter = "plant.alpha"\nvalues = [1.0]\n'
    spec = load_spec(spec_file(tmp_path, body))
    base = prepare_bases(spec, log=lambda _: None)[NAME]
    assert base.paper and expand(spec, {NAME: base})[0].mode == "generate"


def test_a_folder_scenarios_digest_ignores_its_files_time_stamps(tmp_path: Path) -> None:
    import os

    folder = tmp_path / "scen"
    write_sources(paper_scenario(NAME), folder)
    spec = load_spec(
        spec_file(
            tmp_path, '[[axes]]\nparameter = "plant.alpha"\nvalues = [1.0]\n', 'scenario = "scen"\n'
        )
    )
    before = prepare_bases(spec, log=lambda _: None)["scen"].payload.digest
    for path in folder.rglob("*"):
        os.utime(path, (1.7e9, 1.7e9))
    assert prepare_bases(spec, log=lambda _: None)["scen"].payload.digest == before
    ssv = folder / "resources" / "plant.ssv"
    ssv.write_text(ssv.read_text().replace('"1.0"', '"1.00"', 1))
    assert prepare_bases(spec, log=lambda _: None)["scen"].payload.digest != before


def test_relative_values_scale_the_scenarios_start_value(tmp_path: Path) -> None:
    spec = load_spec(
        spec_file(
            tmp_path,
            '[[axes]]\nparameter = "driver.tau_c"\n'
            "random = { low = 0.8, high = 1.2, samples = 2, seed = 3, relative = true }\n",
        )
    )
    bases = prepare_bases(spec, log=lambda _: None)
    nominal = paper_scenario(NAME).component("driver").parameter("tau_c")
    factors = [p.values[0][1] for p in spec.axes[1].points]
    assert all(isinstance(f, Scaled) for f in factors)
    got = [c.values[0][1] for c in expand(spec, bases)]
    assert got == [f.factor * nominal for f in factors]  # type: ignore[operator,union-attr]


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ('parameter = "pump.rate_hz"\nvalues = [1.0]', "no component 'pump'"),
        ('parameter = "plant.mass"\nvalues = [1.0]', "component plant has no variable 'mass'"),
        ('parameter = "plant.theta"\nvalues = [1.0]', "plant.theta is an output"),
        ('parameter = "imu.seed"\nvalues = [1.5]', "value 1.5 is not an Integer"),
        (
            'parameter = "imu.seed"\nvalues = [4294967301]',
            re.escape("value 4294967301 is outside an FMI Integer's range [-2147483648"),
        ),
        ('parameter = "plant.alpha"\nvalues = ["big"]', "value 'big' is not a Real"),
        (
            'parameter = "controller.var_theta"\nvalues = [0.1]',
            "not a parameter the paper scenario sets",
        ),
        ('parameter = "plant.i1"\nvalues = [0.1]', "plant.i1 is an input connected from driver.i1"),
        (
            'event = "controller.theta_ref"\nvalues = [0.1]',
            "no timed event on controller.theta_ref",
        ),
    ],
)
def test_values_a_scenario_cannot_take_are_refused(tmp_path: Path, body: str, needle: str) -> None:
    path = spec_file(tmp_path, f"[[axes]]\n{body}\n")
    spec = load_spec(path)
    with pytest.raises(UserError, match=needle) as info:
        expand(spec, prepare_bases(spec, log=lambda _: None))
    assert str(info.value).startswith(f"file {path}: axis ")
    assert f"scenario {NAME}" in str(info.value)


@pytest.mark.parametrize("variant", ["override", "generate"])
def test_a_connected_input_is_refused_in_either_variant(tmp_path: Path, variant: str) -> None:
    # The master sets a connected input from its source at every step: a start value
    # given to it would change nothing, and ``run --param`` refuses it the same way.
    scenario = NAME if variant == "generate" else str(ROOT / "ssp_scenarios" / NAME)
    path = spec_file(
        tmp_path,
        f'variant = "{variant}"\n[[axes]]\nparameter = "plant.i1"\nvalues = [0.1, 0.2]\n',
        head=f'scenario = "{scenario}"\n',
    )
    spec = load_spec(path)
    with pytest.raises(UserError) as info:
        expand(spec, prepare_bases(spec, log=lambda _: None))
    assert str(info.value) == (
        f"file {path}: axis 'plant.i1', scenario {scenario}: plant.i1 is an input "
        "connected from driver.i1, which sets it at every step"
    )


def test_event_values_of_a_scenario_file_are_overridden(tmp_path: Path) -> None:
    from capsule_cosim.harness.master import TimedEvent

    scenario = dataclasses.replace(
        paper_scenario(NAME),
        events=(TimedEvent(Fraction(3), "controller.theta_ref", "set", math.radians(40.0)),),
    )
    write_sources(scenario, tmp_path / "stepped")
    spec = load_spec(
        spec_file(
            tmp_path,
            '[[axes]]\nevent = "controller.theta_ref"\nat = 3\nvalues = [0.5, 0.6]\n'
            '[[axes]]\nparameter = "plant.alpha"\nvalues = [0.9]\n',
            'scenario = "stepped"\n',
        )
    )
    cells = expand(spec, prepare_bases(spec, log=lambda _: None))
    assert [c.mode for c in cells] == ["override", "override"]
    loaded = override(load_scenario(tmp_path / "stepped", backend="inprocess"), cells[1].values)
    assert loaded.scenario.events[0].value == 0.6
    assert loaded.scenario.events[0].time == Fraction(3)
    assert loaded.scenario.component("plant").parameter("alpha") == 0.9
    assert loaded.scenario.component("camera") == scenario.component("camera")


def test_generated_variant_is_the_paper_scenario_with_the_values(tmp_path: Path) -> None:
    base = paper_scenario(NAME)
    assert generated_variant(NAME, ()) == base
    same = generated_variant(NAME, (("plant.alpha", 0.9), ("controller.theta_ref", 0.4)))
    write_sources(base, tmp_path / "base")
    # a generated variant also moves what the target derives: the estimator's notch
    notch = operating_mode_hz(MpcParams(), 0.4)
    assert notch != base.component("estimator").parameter("notch_hz")
    overridden = override(
        load_scenario(tmp_path / "base", backend="inprocess"),
        (("plant.alpha", 0.9), ("controller.theta_ref", 0.4), ("estimator.notch_hz", notch)),
    ).scenario
    assert same.components == overridden.components  # no step changes: both ways agree
    rate = base.component("controller").parameter("rate_hz")
    assert rate != 20.0 and base.component("controller").step == 1 / Fraction(rate)
    faster = generated_variant(NAME, (("controller.rate_hz", 20.0),))
    assert faster.component("controller").step == Fraction(1, 20)  # the step follows the rate
    assert faster.component("controller").parameter("rate_hz") == 20.0
    with pytest.raises(ValueError, match="alpha"):
        generated_variant(NAME, (("plant.alpha", -0.5),))


@pytest.mark.parametrize(("name", "count"), [("seeds", 160), ("rates", 128), ("tolerance", 64)])
def test_shipped_specs_expand(name: str, count: int) -> None:
    spec = load_spec(ROOT / "sweeps" / f"{name}.toml")
    assert spec.backend == "fmu"
    spec = dataclasses.replace(spec, backend="inprocess")  # no FMU build needed to check
    cells = expand(spec, prepare_bases(spec, log=lambda _: None))
    assert len(cells) == count == spec.cell_count()


def test_the_examples_of_the_documentation_parse() -> None:
    text = (ROOT / "docs" / "sweeps.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    assert len(blocks) >= 5
    parsed = 0
    for block in blocks:
        if "..." in block:
            continue  # the outline of the format
        data = tomllib.loads(block)
        if not {"scenario", "scenarios"} & set(data) and "cases" not in block:
            data["scenario"] = NAME
        spec = spec_from_dict(data, ROOT / "docs" / "sweeps.md")
        assert spec.cell_count() >= 1
        parsed += 1
    assert parsed == len(blocks) - 1

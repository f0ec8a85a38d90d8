"""``--param component.variable=value``: checked like .ssv values, applied to one run."""

from __future__ import annotations

import dataclasses
import math
import re
from fractions import Fraction
from pathlib import Path

import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.run.assemble import run_loaded
from capsule_cosim.harness.run.overrides import apply_overrides, parse_overrides
from capsule_cosim.harness.scenarios.catalogue import labview_scenario, paper_scenario
from capsule_cosim.harness.ssp import LoadedScenario, load_scenario, write_sources


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("scenarios")
    write_sources(paper_scenario("mpc_cam30_0to30"), root / "local")
    write_sources(labview_scenario(), root / "labview")
    return root


def load(folder: Path, name: str) -> LoadedScenario:
    return load_scenario(folder / name, backend="inprocess")


@pytest.mark.parametrize(
    ("item", "needle"),
    [
        ("link.port", "expected component.variable=value"),
        ("port=5", "expected component.variable=value"),
        ("pc2.port=5", "has no component 'pc2' (components: imu, camera, estimator, link"),
        ("link.hostname=10", "component link (LabviewLink) has no variable 'hostname'"),
        ("link.u1=0.5", "link.u1 is an output"),
        ("link.port=50123.5", "'50123.5' is not an Integer"),
        ("link.timeout_s=fast", "'fast' is not a Real"),
        ("plant.theta0=nan", "value nan is not finite"),
    ],
)
def test_bad_overrides_name_what_is_wrong(folder: Path, item: str, needle: str) -> None:
    loaded = load(folder, "labview")
    with pytest.raises(UserError, match=needle.replace("(", r"\(").replace(")", r"\)")) as info:
        parse_overrides(loaded, [item])
    assert str(info.value).startswith(f"--param {item}:")


def test_overrides_are_typed_and_replace_or_add_start_values(folder: Path) -> None:
    loaded = load(folder, "labview")
    items = ["link.port=50123", "link.timeout_s=0.25", "link.mode=1"]
    parsed = parse_overrides(loaded, items)
    assert [(o.variable, o.value) for o in parsed] == [
        ("port", 50123),
        ("timeout_s", 0.25),
        ("mode", 1),
    ]
    assert isinstance(parsed[0].value, int) and isinstance(parsed[1].value, float)
    before = dict(loaded.scenario.component("plant").parameters)
    apply_overrides(loaded, items)
    link = dict(loaded.scenario.component("link").parameters)
    assert link["port"] == 50123 and link["timeout_s"] == 0.25 and link["mode"] == 1
    assert list(link).count("port") == 1
    assert dict(loaded.scenario.component("plant").parameters) == before


def test_an_input_its_connection_sets_is_refused(folder: Path) -> None:
    """The connection overwrites an input at every step: a start value would do nothing."""
    with pytest.raises(
        UserError, match=re.escape("link.theta_hat is an input connected from estimator.theta_hat")
    ):
        parse_overrides(load(folder, "labview"), ["link.theta_hat=0.1"])


def test_override_changes_the_run(folder: Path) -> None:
    """plant.theta0 = 10 deg: the run starts there; without it from 0 deg."""
    theta0 = math.radians(10.0)
    stop = Fraction(1, 10)
    plain = run_loaded(load(folder, "local"), "inprocess", stop)
    moved = run_loaded(
        apply_overrides(load(folder, "local"), [f"plant.theta0={theta0!r}"]), "inprocess", stop
    )
    assert plain.data["plant.theta"][0] == 0.0
    assert moved.data["plant.theta"][0] == pytest.approx(theta0, abs=1e-12)


def test_ranges_are_checked_like_ssv_values(folder: Path) -> None:
    """A value outside the variable's declared range is refused naming the override, as an
    ``.ssv`` value is refused naming its file."""
    with pytest.raises(
        UserError,
        match=re.escape("--param link.port=0: value 0 is below the minimum >= 1 declared for "),
    ):
        apply_overrides(load(folder, "labview"), ["link.port=0"])


def test_a_declared_range_the_model_does_not_enforce_is_checked(folder: Path) -> None:
    """A model that declares a narrower range than it enforces (an FMU of another tool
    that checks nothing, say): its ``.ssv`` values outside it are refused at load, and so
    is the same value given for one run."""
    loaded = load(folder, "local")
    camera = loaded.variables["camera"]
    camera["noise"] = dataclasses.replace(camera["noise"], max=0.1)
    with pytest.raises(
        UserError,
        match=re.escape(
            "--param camera.noise=0.5: value 0.5 is above the maximum <= 0.1 declared for "
            "camera.noise"
        ),
    ):
        parse_overrides(loaded, ["camera.noise=0.5"])
    assert [o.value for o in parse_overrides(loaded, ["camera.noise=0.1"])] == [0.1]

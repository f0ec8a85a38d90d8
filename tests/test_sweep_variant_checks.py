"""A cell's variant is checked as ``capsule-cosim run`` checks its scenario; spec entries of
the wrong kind are refused in one line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.sweep import expand, load_spec, prepare_bases
from capsule_cosim.harness.sweep.runner import check_stop_times
from capsule_cosim.harness.sweep.worker import CellSettings, generated_variant, run_cell

ROOT = Path(__file__).resolve().parents[1]
NAME = "mpc_cam30_0to30"
FAST = "samples more than once per base step of 0.001 s (at most 1000 Hz)"


def spec_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text('backend = "inprocess"\nmetrics = ["iae_deg_s"]\n' + text)
    return path


def test_a_generated_variant_refuses_a_rate_a_run_refuses(tmp_path: Path) -> None:
    """``capsule-cosim run --param camera.hold_rate_hz=2000`` is refused: the generated
    cell fails with the run's reason instead of reporting 'ok'."""
    with pytest.raises(
        UserError, match=re.escape(f"component camera: hold_rate_hz = 2000 Hz {FAST}")
    ):
        generated_variant(NAME, [("camera.hold_rate_hz", 2000.0)])
    path = spec_file(
        tmp_path,
        f'scenario = "{NAME}"\nstop_time = 1.0\n'
        '[[axes]]\nparameter = "camera.hold_rate_hz"\nvalues = [2000.0]\n',
    )
    spec = load_spec(path)
    bases = prepare_bases(spec, log=lambda _: None)
    (cell,) = expand(spec, bases)
    check_stop_times(spec, bases, [cell])  # left to the cell, as a value out of range
    settings = CellSettings(spec.stop_time, spec.backend, spec.exchange, spec.metrics)
    row = run_cell(cell, settings, bases[NAME].payload)
    assert row["status"] == "failed" and FAST in row["error"]


def test_an_overridden_variant_is_checked_with_the_steps_its_rates_move(
    tmp_path: Path,
) -> None:
    """At 6 Hz every component of the scenario file steps at 1 ms (``rederive_steps``):
    1e6 s is then more than an hour of steps, as ``capsule-cosim run --param`` says."""
    folder = ROOT / "ssp_scenarios" / NAME
    text = f'scenario = "{folder}"\nstop_time = 1e6\n[[axes]]\nparameter = "controller.rate_hz"\n'
    kept = load_spec(spec_file(tmp_path, text + "values = [10.0]\n"))
    bases = prepare_bases(kept, log=lambda _: None)
    check_stop_times(kept, bases, expand(kept, bases))  # the SSD's steps: under an hour
    path = spec_file(tmp_path, text + "values = [6.0]\n")
    moved = load_spec(path)
    bases = prepare_bases(moved, log=lambda _: None)
    with pytest.raises(UserError) as info:  # what run_sweep checks before anything starts
        check_stop_times(moved, bases, expand(moved, bases))
    assert str(info.value) == (
        f"file {path}: stop_time 1e+06 s means 6e+09 component steps in a cell of scenario "
        f"{folder} with controller.rate_hz = 6.0, at least 1.67 h of wall time for that "
        "cell alone; add --yes to run it"
    )


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        (
            f'scenario = "{NAME}"\n[[axes]]\nparameter = "plant.alpha"\nvalues = [1.0]\n'
            '[figures]\nheatmap = [["plant.alpha"], "plant.c_theta"]\n',
            "figures.heatmap: ['plant.alpha'] is not a one-parameter axis of this spec",
        ),
        (
            'scenarios = ["mpc_cam30_0to30", "mpc_cam5_0to30"]\n'
            '[[axes]]\nparameter = "plant.alpha"\nvalues = [1.0, 0.9]\n'
            '[figures]\nheatmap = ["plant.alpha", "scenario"]\n',
            "figures.heatmap: 'scenario' is not an axis of numbers",
        ),
        (
            '[[axes]]\nname = "c"\ncases = [{ label = "a", scenario = 3 }]\n',
            "axes[0] (c): cases[0]: scenario 3 is not a name or path",
        ),
        (
            '[[axes]]\nname = "c"\ncases = [{ label = "a", scenario = "" }]\n',
            "axes[0] (c): cases[0]: scenario '' is not a name or path",
        ),
        (
            f'scenario = "{NAME}"\n[[axes]]\nparameter = "plant.alpha"\n'
            "random = { low = -1e308, high = 1e308, samples = 2, seed = 1 }\n",
            "axes[0] (plant.alpha): random: low -1e+308 and high 1e+308 span more than a float holds",
        ),
        (
            f'scenario = "{NAME}"\ndescription = {{ a = 1 }}\n',
            "description {'a': 1} is not a string",
        ),
        (
            f'scenario = "{NAME}"\n[[axes]]\nname = "seed"\n'
            'parameters = ["controller.rate_hz", "camera.hold_rate_hz"]\nvalues = [[6.0, 5.0]]\n',
            "axes[0]: the name 'seed' is the [seeds] table's",
        ),
    ],
    ids=[
        "heatmap-list",
        "heatmap-scenario",
        "case-scenario-int",
        "case-scenario-empty",
        "random-span",
        "description",
        "axis-named-seed",
    ],
)
def test_spec_entries_of_the_wrong_kind_are_one_line(
    tmp_path: Path, body: str, needle: str
) -> None:
    path = spec_file(tmp_path, body)
    with pytest.raises(UserError) as info:
        load_spec(path)
    assert str(info.value) == f"file {path}: {needle}"

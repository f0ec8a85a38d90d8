"""Bring your own component: a user's Block or a foreign FMU into a paper scenario.

The two worked examples of docs/extending.md run from a temporary folder outside the
repository, as a user would (the command line in a subprocess): the PID controller
(examples/pid_controller.py) built with ``capsule-cosim build --component`` and the
other lab's plant (examples/foreign_plant/) built with pythonfmu, each checked,
swapped into mpc_cam30_0to30 and run for 2 s. The slot contract's refusals are one
test each, and the built-in FMUs pass the same check.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from test_fmu_support import built_fmus

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.custom import build_component, load_block
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.slots import (
    SLOTS,
    check_slot,
    contract_table,
    slot_contract,
)
from capsule_cosim.harness.scenarios.swap import swap
from capsule_cosim.harness.ssp import load_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SCENARIO = "mpc_cam30_0to30"


def cli(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``capsule-cosim ARGS`` in a fresh interpreter, from ``cwd``."""
    cmd = [sys.executable, "-m", "capsule_cosim.harness.cli.main", *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=900)


def refusal_lines(result: subprocess.CompletedProcess[str]) -> list[str]:
    """The mismatch lines of a refused check (exit status 2, no traceback)."""
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    first, *lines = result.stderr.strip().splitlines()
    assert "does not fit slot" in first
    return [line.strip() for line in lines]


# --- the contract ------------------------------------------------------------------
def test_contract_is_what_the_slot_components_share() -> None:
    for slot in SLOTS:
        contract = slot_contract(slot)
        members = [c for c in COMPONENTS.values() if c.role == slot]
        for ctype in members:
            ports = {
                (p.name, caus): p
                for caus, group in (("input", ctype.block.INPUTS), ("output", ctype.block.OUTPUTS))
                for p in group
            }
            for want in contract:
                have = ports[(want.name, want.causality)]
                assert have.kind == want.type, (ctype.name, want.name)
                assert (have.unit if have.kind == "Real" else "") == want.unit, want.name
    controller = {(p.name, p.causality) for p in slot_contract("controller")}
    assert ("theta_ref", "input") in controller and ("u4", "output") in controller
    # The link's extra ports are not part of the controller slot.
    assert ("age", "output") not in controller
    counters = [p.name for p in slot_contract("estimator") if p.counter]
    assert counters == ["imu_sample", "frame"]


def test_extending_doc_states_the_contracts() -> None:
    assert contract_table() in (ROOT / "docs" / "extending.md").read_text()


@pytest.mark.slow
def test_builtin_fmus_fit_their_slots(tmp_path_factory: pytest.TempPathFactory) -> None:
    fmus = built_fmus(tmp_path_factory.getbasetemp())
    for name, path in fmus.items():
        fit = check_slot(path, COMPONENTS[name].role)
        assert fit.fits, (name, fit.mismatches)
        assert fit.notes == ()


# --- refusals ------------------------------------------------------------------------
CONTROLLER_PORTS = {
    "inputs": [
        ("theta_ref", "rad", "Real"),
        ("theta_hat", "rad", "Real"),
        ("omega_hat", "rad/s", "Real"),
        *((f"i{k}", "A", "Real") for k in range(1, 5)),
    ],
    "outputs": [(f"u{k}", "A", "Real") for k in range(1, 5)],
}
ESTIMATOR_PORTS = {
    "inputs": [
        ("gyro", "rad/s", "Real"),
        ("acc_x", "m/s2", "Real"),
        ("acc_z", "m/s2", "Real"),
        ("imu_sample", "1", "Integer"),
        ("theta_cam", "rad", "Real"),
        ("frame", "1", "Integer"),
    ],
    "outputs": [
        ("theta_hat", "rad", "Real"),
        ("omega_hat", "rad/s", "Real"),
        ("bias_hat", "rad/s", "Real"),
        ("var_theta", "rad2", "Real"),
    ],
}


def write_block(folder: Path, name: str, inputs: list, outputs: list) -> Path:
    """A minimal Block with the given ports (it holds its outputs at zero)."""

    def ports(group: list) -> str:
        return "".join(f"        Port({n!r}, {u!r}, {n!r}, kind={k!r}),\n" for n, u, k in group)

    path = folder / f"{name.lower()}.py"
    path.write_text(
        textwrap.dedent(
            '''\
            """A test block."""

            from __future__ import annotations

            from dataclasses import dataclass

            from capsule_cosim.components.base import Block, Parameters, Port, parameter


            @dataclass(frozen=True)
            class {name}Params(Parameters):
                gain: float = parameter(1.0, "1", "a gain", "test", low=0.0, high=10.0)


            class {name}(Block):
                """A block for the slot tests."""

                INPUTS = (
            {inputs}    )
                OUTPUTS = (
            {outputs}    )

                def __init__(self, params: {name}Params | None = None) -> None:
                    super().__init__()
                    self.params = params or {name}Params()

                def _step(self, t: float, h: float) -> None:
                    pass

                def reset(self) -> None:
                    pass
            '''
        ).format(name=name, inputs=ports(inputs), outputs=ports(outputs))
    )
    return path


def _without(group: list, name: str) -> list:
    return [p for p in group if p[0] != name]


def _replaced(group: list, name: str, unit: str, kind: str) -> list:
    return [(n, unit, kind) if n == name else (n, u, k) for n, u, k in group]


MISFITS = {
    "NoOmegaHat": (
        "controller",
        _without(CONTROLLER_PORTS["inputs"], "omega_hat"),
        CONTROLLER_PORTS["outputs"],
        ["missing variable: input omega_hat (Real, rad/s): pitch-rate estimate"],
    ),
    "MilliampCommand": (
        "controller",
        CONTROLLER_PORTS["inputs"],
        _replaced(CONTROLLER_PORTS["outputs"], "u1", "mA", "Real"),
        ["u1: unit mA, the slot needs A"],
    ),
    "IntegerEstimate": (
        "controller",
        _replaced(CONTROLLER_PORTS["inputs"], "theta_hat", "1", "Integer"),
        CONTROLLER_PORTS["outputs"],
        ["theta_hat: type Integer, the slot needs Real"],
    ),
    "NoCounters": (
        "estimator",
        _without(_without(ESTIMATOR_PORTS["inputs"], "imu_sample"), "frame"),
        ESTIMATOR_PORTS["outputs"],
        [
            "missing sample counter: input imu_sample (Integer): IMU delivered-sample counter",
            "missing sample counter: input frame (Integer): camera held-sample counter",
        ],
    ),
}


@pytest.fixture(scope="module")
def misfits(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The four misfit FMUs, built from Blocks in a folder outside the repository."""
    folder = tmp_path_factory.mktemp("misfits")
    out = {}
    for name, (_, inputs, outputs, _) in MISFITS.items():
        src = write_block(folder, name, inputs, outputs)
        out[name] = build_component(f"{src}:{name}", dest=folder / "fmus")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MISFITS))
def test_check_slot_refuses_with_one_line_per_mismatch(
    misfits: dict[str, Path], name: str, tmp_path: Path
) -> None:
    slot, _, _, expected = MISFITS[name]
    assert validate_fmu(str(misfits[name])) == []
    lines = refusal_lines(cli("check-slot", misfits[name], "--slot", slot, cwd=tmp_path))
    assert lines == expected


@pytest.mark.slow
def test_swap_refuses_a_misfit_and_writes_nothing(misfits: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "new.ssp"
    fmu = misfits["NoOmegaHat"]
    result = cli("swap", SCENARIO, "--slot", "controller", "--fmu", fmu, "--out", out, cwd=tmp_path)
    assert refusal_lines(result) == MISFITS["NoOmegaHat"][3]
    assert not out.exists()


def _rewritten(fmu: Path, dest: Path, keep: Callable[[str], bool], xml: bytes = b"") -> Path:
    """A copy of ``fmu`` with the members ``keep`` accepts, ``fmiVersion="2.0"`` in its
    model description replaced by ``xml`` when given."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w") as out:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml" and xml:
                data = data.replace(b'fmiVersion="2.0"', xml)
            if keep(item.filename):
                out.writestr(item, data)
    return dest


def test_an_fmu_without_a_binary_here_fits_but_is_not_swapped_in(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    """The contract holds whatever the platform; the swapped archive must run here."""
    mpc = built_fmus(tmp_path_factory.getbasetemp())["MpcController"]
    fmu = _rewritten(mpc, tmp_path / "elsewhere.fmu", lambda n: not n.startswith("binaries/"))
    fit = check_slot(fmu, "controller")
    assert fit.fits
    (note,) = fit.notes
    assert note.startswith("FMU elsewhere.fmu has no binary for this platform (binaries/")
    assert note.endswith("it has no binaries (it cannot run on this machine)")
    out = tmp_path / "new.ssp"
    with pytest.raises(UserError, match=r"^--fmu: FMU .*elsewhere.fmu has no binary"):
        swap(SCENARIO, "controller", fmu, out, log=lambda line: None)
    assert not out.exists()


def test_an_fmu_of_another_fmi_version_is_named_so(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    mpc = built_fmus(tmp_path_factory.getbasetemp())["MpcController"]
    fmu = _rewritten(mpc, tmp_path / "v3.fmu", lambda n: True, b'fmiVersion="3.0"')
    with pytest.raises(UserError) as refused:
        check_slot(fmu, "controller")
    assert str(refused.value) == (
        f"FMU {fmu}: cannot read its model description: it is an FMI 3.0 FMU; "
        "FMI 2.0 co-simulation FMUs are supported"
    )


def test_check_slot_refuses_unknown_slot_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="unknown slot 'brain'"):
        check_slot(tmp_path / "x.fmu", "brain")
    with pytest.raises(UserError, match="no such file"):
        check_slot(tmp_path / "x.fmu", "plant")


# --- building a user's Block -----------------------------------------------------------
@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("x = (\n", "line 1"),
        ("import not_a_module_anywhere\n", "import fails: ModuleNotFoundError"),
        ("import sys\nsys.exit()\n", r"import exits \(SystemExit: None\)"),
        ("raise SystemExit(3)\n", r"import exits \(SystemExit: 3\)"),
        ("class Other:\n    pass\n", "no class Thing"),
        (
            "class Thing:\n    pass\n",
            "Thing is not a subclass of capsule_cosim.components.base.Block",
        ),
        (
            "from capsule_cosim.components.base import Block\n"
            "class Thing(Block):\n"
            "    def __init__(self, gain: float = 1.0) -> None:\n"
            "        super().__init__()\n"
            "    def _step(self, t, h): pass\n"
            "    def reset(self): pass\n",
            "must take a frozen Parameters dataclass",
        ),
    ],
)
def test_bad_component_is_one_line(tmp_path: Path, body: str, message: str) -> None:
    src = tmp_path / "thing.py"
    src.write_text(body)
    with pytest.raises(UserError, match=message) as err:
        load_block(src, "Thing", "Thing")
    assert "\n" not in str(err.value) and str(src) in str(err.value)


def test_component_name_must_not_shadow_a_builtin(tmp_path: Path) -> None:
    src = write_block(tmp_path, "Gain", CONTROLLER_PORTS["inputs"], CONTROLLER_PORTS["outputs"])
    result = cli("build", "--component", f"{src}:Gain", "--name", "MpcController", cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "--name MpcController: MpcController is a built-in component" in result.stderr


def test_a_class_named_as_a_builtin_is_named_without_blaming_name(tmp_path: Path) -> None:
    src = write_block(tmp_path, "Ekf", *ESTIMATOR_PORTS.values())
    result = cli("build", "--component", f"{src}:Ekf", "--dest", str(tmp_path), cwd=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    (line,) = result.stderr.strip().splitlines()
    assert line.endswith(
        "class Ekf (the model name without --name): Ekf is a built-in component; give the FMU "
        "another name with --name"
    )


def test_a_parameter_the_fmu_cannot_expose_is_named_at_build(tmp_path: Path) -> None:
    src = write_block(tmp_path, "Gain", CONTROLLER_PORTS["inputs"], CONTROLLER_PORTS["outputs"])
    text = src.read_text()
    gain = '    gain: float = parameter(1.0, "1", "a gain", "test", low=0.0, high=10.0)\n'
    assert gain in text
    src.write_text(text.replace(gain, gain + "    verbose: bool = False\n"))
    result = cli("build", "--component", f"{src}:Gain", "--dest", str(tmp_path), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (
        "note: Gain.verbose (bool) is not an FMU parameter (only float and int fields are); "
        "it keeps its default"
    ) in result.stderr
    assert "gain" not in result.stderr


@pytest.mark.parametrize("name", ["MyCtrlé", "2Ctrl", "class", "my-ctrl"])
def test_component_name_must_be_an_ascii_identifier(name: str) -> None:
    from capsule_cosim.harness.fmu.custom import check_name

    with pytest.raises(UserError, match=f"--name {name}: the model name must be an ASCII"):
        check_name(name)
    assert check_name("My_Ctrl2") == "My_Ctrl2"


# --- the two worked examples --------------------------------------------------------------
ISOLATED_RUN = """
import importlib.abc, sys
class NoProject(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "capsule_cosim" or name.startswith("capsule_cosim."):
            raise ImportError(name)
sys.meta_path.insert(0, NoProject())
from fmpy import simulate_fmu
result = simulate_fmu(sys.argv[1], stop_time=1.2, output_interval=0.02, output=["u1"])
assert not [m for m in sys.modules if m.startswith("capsule_cosim.")]
print(result["u1"][-1])
"""


def _run_two_seconds(archive: Path, cwd: Path) -> dict:
    result = cli("run", archive, "--stop-time", "2", "--out", cwd / "run", "--no-plot", cwd=cwd)
    assert result.returncode == 0, result.stderr
    metrics = json.loads((cwd / "run" / "metrics.json").read_text())
    assert metrics["completed"] is True
    rows = (cwd / "run" / "results.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(2.0)
    return metrics


@pytest.mark.slow
def test_pid_example_builds_swaps_and_runs(tmp_path: Path) -> None:
    shutil.copy(EXAMPLES / "pid_controller.py", tmp_path)
    built = cli("build", "--component", "pid_controller.py:PidController", cwd=tmp_path)
    assert built.returncode == 0, built.stderr
    fmu = tmp_path / "PidController.fmu"
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    assert variables["kp"].causality == "parameter" and variables["kp"].unit == "A/rad"
    assert variables["ki"].min == "0.0" and variables["rate_hz"].unit == "Hz"
    assert variables["theta_hat"].unit == "rad" and variables["theta_hat"].displayUnit == "deg"
    with zipfile.ZipFile(fmu) as zf:
        assert "resources/capsule-cosim-block/pid_controller.py" in zf.namelist()
    # The FMU carries what it imports of the project: it runs where capsule_cosim is not
    # importable (numpy and scipy come from the host, as for every pythonfmu FMU).
    alone = subprocess.run(
        [sys.executable, "-c", ISOLATED_RUN, str(fmu)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert alone.returncode == 0, alone.stderr
    u1 = float(alone.stdout.split()[-1])
    assert 0.0 < u1 <= 0.5 * 0.2 + 1e-9  # the slew limit since control start at 1 s

    checked = cli("check-slot", fmu, "--slot", "controller", cwd=tmp_path)
    assert checked.returncode == 0 and "fits slot controller" in checked.stdout

    out = tmp_path / "pid_cam30_0to30.ssp"
    swapped = cli(
        "swap",
        SCENARIO,
        "--slot",
        "controller",
        "--fmu",
        fmu,
        "--step",
        "0.02",
        "--out",
        out,
        cwd=tmp_path,
    )
    assert swapped.returncode == 0, swapped.stderr
    loaded = load_scenario(out)
    try:
        ctl = loaded.scenario.component("controller")
        assert ctl.source == "resources/PidController.fmu"
        assert float(ctl.step) == pytest.approx(0.02)
        params = dict(ctl.parameters)
        defaults = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
        assert {k: float(params[k]) for k in defaults} == defaults
        assert params["theta_ref"] == pytest.approx(0.5235987755982988)  # the scenario's
        assert loaded.scenario.name == "pid_cam30_0to30"
    finally:
        loaded.cleanup()
    metrics = _run_two_seconds(out, tmp_path)
    assert metrics["scenario"] == "pid_cam30_0to30"


@pytest.mark.slow
def test_foreign_plant_example_checks_swaps_and_runs(tmp_path: Path) -> None:
    shutil.copy(EXAMPLES / "foreign_plant" / "lab_pitch_plant.py", tmp_path)
    built = subprocess.run(
        [sys.executable, "-m", "pythonfmu", "build", "-f", "lab_pitch_plant.py"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert built.returncode == 0, built.stderr
    fmu = tmp_path / "LabPitchPlant.fmu"
    assert validate_fmu(str(fmu)) == []

    checked = cli("check-slot", fmu, "--slot", "plant", cwd=tmp_path)
    assert checked.returncode == 0, checked.stderr
    assert "note: theta: no unit declared (the slot's is rad)" in checked.stdout

    out = tmp_path / "lab_plant_0to30.ssp"
    swapped = cli("swap", SCENARIO, "--slot", "plant", "--fmu", fmu, "--out", out, cwd=tmp_path)
    assert swapped.returncode == 0, swapped.stderr
    loaded = load_scenario(out)
    try:
        plant = loaded.scenario.component("plant")
        assert plant.source == "resources/LabPitchPlant.fmu"
        assert dict(plant.parameters)["c_theta"] == pytest.approx(2.0e-7)
    finally:
        loaded.cleanup()
    _run_two_seconds(out, tmp_path)


@pytest.mark.slow
def test_pid_defaults_are_its_design() -> None:
    sys.path.insert(0, str(EXAMPLES))
    try:
        from pid_controller import PidParams
        from pid_design import design
    finally:
        sys.path.remove(str(EXAMPLES))
    d = design()
    p = PidParams()
    assert p.kp == pytest.approx(d.kp, abs=0.01)
    assert p.ki == pytest.approx(d.ki, rel=0.05)
    assert p.kd == 0.0
    assert p.ref_bandwidth_rad_s == pytest.approx(d.ref_bandwidth_rad_s, rel=0.02)
    assert max(d.ms.values()) <= 1.4 + 1e-9


def test_pid_plan_starts_within_the_torque_map_from_an_estimate_below_the_stop() -> None:
    """On the lower stop a noisy estimate reads a little below 0 deg; the plan starts at
    the stop, so the torque map is never asked outside its table."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        from pid_controller import PidController, PidParams
    finally:
        sys.path.remove(str(EXAMPLES))
    block = PidController(PidParams())
    block.set_inputs(theta_hat=-3e-4, omega_hat=0.0, theta_ref=0.5236)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for k in range(200):
            block.do_step(0.01 * k, 0.01)
    assert block.reference is not None and block.reference[0] >= 0.0

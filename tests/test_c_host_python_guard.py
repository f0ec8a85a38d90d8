"""A C host's wrong calls to a Python FMU: refused as the native twin refuses them.

The host ``tests/c_host/calls.c`` makes the FMI calls it is given, in order, and prints
each status. A call the Python FMU's binary refuses returns fmi2Error (3) with one
message at ``logStatusError``, in the native twin's words, and the instance goes on as
if the call had not been made. A value the adapter refuses (a parameter out of range, a
tunable parameter's value) is fmi2Error too, with the adapter's message, and a fixed
parameter set in Step Mode is ignored with fmi2Warning and a warning; both reach the host
with logging off, and the other messages follow the host's logging setting. The
host setup is the one of ``test_c_host_python.py`` (``PYTHONPATH`` alone).
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from test_c_host_python import HOST_SOURCE, c_host_args, host_env, refused_instantiate
from test_fmu_support import built_fmus

from capsule_cosim.harness.fmu.hosts import compile_host, site_packages
from capsule_cosim.harness.fmu.interface_doc import interface_markdown
from capsule_cosim.harness.fmu.native import build_native_fmu, compiler, skip_reason
from capsule_cosim.harness.fmu.python_loader import VARIABLE_TABLE

CALLS_SOURCE = Path(__file__).with_name("c_host") / "calls.c"
LOGGED = "[calls] logStatusError (3): "
"""How the host prints a message its logger receives at logStatusError."""
WARNED = "[calls] logStatusWarning (1): "
"""How it prints one at logStatusWarning."""
UNKNOWN = 100000
"""A value reference no FMU here has."""
STEPS = ["step"] * 30
"""30 ms of 1 ms steps: the IMU's first sample (20 ms latency) reaches its outputs."""

pytestmark = pytest.mark.skipif(compiler() is None, reason="no C compiler (cc) for the hosts")


@pytest.fixture(scope="module")
def calls_host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("calls") / "calls"
    return compile_host(CALLS_SOURCE, exe, ("-O1", "-Wall", "-Wextra", "-Werror"))


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    exe = tmp_path_factory.mktemp("host") / "host"
    return compile_host(HOST_SOURCE, exe, ("-O1", "-Wall", "-Wextra", "-Werror"))


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def extracted(fmus: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Imu, MpcController and CameraOnlyEstimator, extracted once (read only)."""
    out = tmp_path_factory.mktemp("extracted")
    names = ("Imu", "MpcController", "CameraOnlyEstimator")
    return {n: Path(extract(str(fmus[n]), unzipdir=str(out / n))) for n in names}


@pytest.fixture(scope="module")
def native_imu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The Imu's native twin, built and extracted once (read only)."""
    out = tmp_path_factory.mktemp("native_imu")
    return Path(extract(str(build_native_fmu("ImuNative", out)), unzipdir=str(out / "native")))


def refs(folder: Path) -> dict[str, int]:
    """Variable name -> value reference of the extracted FMU ``folder``."""
    return {v.name: v.valueReference for v in read_model_description(str(folder)).modelVariables}


def run_calls(
    host: Path,
    folder: Path,
    *calls: str,
    logger: bool = True,
    logging_on: bool = False,
    name: bool = True,
    resources: bool = True,
) -> tuple[int, list[str], list[str], str]:
    """Make ``calls`` on the extracted FMU ``folder``: (exit code, the host's line per
    call, the messages logged at logStatusError, all of stderr). ``name`` and
    ``resources`` False: fmi2Instantiate gets NULL for the instance name or the resource
    location."""
    md = read_model_description(str(folder))
    options = ([] if logger else ["--no-logger"]) + (["--logging-on"] if logging_on else [])
    options += ([] if name else ["--no-name"]) + ([] if resources else ["--no-resources"])
    args = [str(host), str(folder), md.coSimulation.modelIdentifier, md.guid, *options, *calls]
    proc = subprocess.run(
        args, env=host_env(site_packages()), capture_output=True, text=True, timeout=120
    )
    lines = proc.stderr.splitlines()
    logged = [ln.removeprefix(LOGGED) for ln in lines if ln.startswith(LOGGED)]
    return proc.returncode, proc.stdout.splitlines(), logged, proc.stderr


def test_an_unknown_value_reference_is_an_error_and_the_next_call_works(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    vr = refs(extracted["Imu"])
    head = ["setup", "enter", "exit", f"setreal:{vr['omega']}=0.4"]
    tail = [*STEPS, f"getreal:{vr['gyro']}", "terminate"]
    wrong = [f"getreal:{UNKNOWN}", f"setinteger:{UNKNOWN}=1"]
    code, lines, logged, stderr = run_calls(calls_host, extracted["Imu"], *head, *wrong, *tail)
    assert code == 0, stderr[-2000:]
    assert lines[4:6] == [f"getreal:{UNKNOWN} 3", f"setinteger:{UNKNOWN}=1 3"]
    assert logged == [
        f"Imu: fmi2GetReal: no variable with value reference {UNKNOWN}",
        f"Imu: fmi2SetInteger: no variable with value reference {UNKNOWN}",
    ]
    # every other call as in a run without the refused ones, the value read included
    _, clean, _, _ = run_calls(calls_host, extracted["Imu"], *head, *tail)
    assert lines[:4] + lines[6:] == clean
    assert all(ln.split()[1] == "0" for ln in clean)


def test_a_variable_of_another_type_is_an_error(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    vr = refs(extracted["Imu"])
    wrong = [
        f"getinteger:{vr['gyro']}",
        f"getreal:{vr['seed']}",
        f"setinteger:{vr['omega']}=1",
        f"setreal:{vr['gyro']}=1",
        "getboolean:0",
        "setstring:0=x",
    ]
    code, lines, logged, stderr = run_calls(
        calls_host, extracted["Imu"], "setup", "enter", "exit", *wrong, "step"
    )
    assert code == 0, stderr[-2000:]
    assert lines[3:] == [f"{call} 3" for call in wrong] + ["step 0"]
    assert logged == [
        "Imu: fmi2GetInteger: variable gyro is of another type",
        "Imu: fmi2GetReal: variable seed is of another type",
        "Imu: fmi2SetInteger: variable omega is of another type",
        "Imu: output gyro cannot be set",
        "Imu: fmi2GetBoolean: the model has no Boolean variable",
        "Imu: fmi2SetString: the model has no String variable",
    ]


def test_a_step_outside_step_mode_is_an_error_and_drops_no_parameter(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # Unchecked, a step before initialization makes the adapter build the model at once,
    # and a parameter set afterwards in Initialization Mode is then ignored.
    vr = refs(extracted["Imu"])
    offset = f"setreal:{vr['acc_offset_x']}=0.5"
    run = ["setup", "enter", offset, "exit", *STEPS, f"getreal:{vr['acc_x']}", "terminate"]
    code, lines, logged, stderr = run_calls(calls_host, extracted["Imu"], "step", *run, "step")
    assert code == 0, stderr[-2000:]
    assert (lines[0], lines[-1]) == ("step 3", "step 3")
    assert logged == ["Imu: fmi2DoStep before initialization or after termination"] * 2
    _, clean, _, _ = run_calls(calls_host, extracted["Imu"], *run)
    assert lines[1:-1] == clean
    _, default, _, _ = run_calls(calls_host, extracted["Imu"], *(c for c in run if c != offset))
    assert clean[-2] != default[-2]  # the offset is in acc_x


def test_a_wrong_guid_fails_instantiate_with_one_line(
    host: Path, extracted: dict[str, Path]
) -> None:
    folder = extracted["Imu"]
    guid, wrong = read_model_description(str(folder)).guid, "{00000000-0000-0000-0000-000000000000}"
    args = c_host_args(host, folder, "Imu")
    args[3] = wrong
    line, lines = refused_instantiate(args, site_packages(), "Imu")
    text = f"Imu: GUID {wrong} does not match this binary's {guid}"
    assert line == f"FMU {text}"
    assert [ln for ln in lines if ln.startswith("[host] ")] == [
        f"[host] logStatusError (3): {text}"
    ]


@pytest.mark.parametrize(
    ("table", "reason"),
    [
        (None, "No such file or directory"),
        ("capsule-cosim variables 1\nguid\n", "line 2 is not as the build writes it"),
    ],
)
def test_a_missing_or_garbled_variable_table_fails_instantiate_with_one_line(
    fmus: dict[str, Path], host: Path, table: str | None, reason: str, tmp_path: Path
) -> None:
    folder = Path(extract(str(fmus["Imu"]), unzipdir=str(tmp_path / "fmu")))
    path = folder.resolve() / "resources" / VARIABLE_TABLE
    if table is None:
        path.unlink()
    else:
        path.write_text(table)
    line, _ = refused_instantiate(c_host_args(host, folder, "Imu"), site_packages(), "Imu")
    assert line == f"FMU Imu: cannot read the variable table {path} ({reason})"


def test_without_a_logger_the_instance_runs_and_logs_nothing(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # FMI 2.0 asks for a logger; the native FMUs run without one, silent, and so does
    # this one, whose Python side logs a warning here (a fixed parameter set too late).
    vr = refs(extracted["Imu"])
    calls = ["setup", "enter", "exit", f"setinteger:{vr['seed']}=3", f"getreal:{UNKNOWN}", "step"]
    code, lines, _, stderr = run_calls(
        calls_host, extracted["Imu"], *calls, logger=False, logging_on=True
    )
    assert (code, stderr) == (0, "")
    assert [ln.split()[1] for ln in lines] == ["0", "0", "0", "1", "3", "0"]
    _, _, _, with_logger = run_calls(calls_host, extracted["Imu"], *calls, logging_on=True)
    warning = "[calls] logStatusWarning (1): Imu: parameter seed is fixed after initialization"
    assert warning in with_logger.splitlines()


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
def test_a_null_instance_name_runs_as_the_native_twin_and_a_null_resource_location_is_one_line(
    calls_host: Path, extracted: dict[str, Path], native_imu: Path
) -> None:
    # FMI 2.0 asks for both; the native FMUs take the model's name for none, and
    # pythonfmu aborted the host on either (std::logic_error from a NULL string).
    calls = ["setup", "enter", "exit", "step", f"getreal:{UNKNOWN}"]
    for folder, model in ((extracted["Imu"], "Imu"), (native_imu, "ImuNative")):
        code, lines, _, stderr = run_calls(calls_host, folder, *calls, name=False)
        assert code == 0, stderr[-2000:]
        assert [ln.split()[1] for ln in lines] == ["0", "0", "0", "0", "3"]
        text = f"{model}: fmi2GetReal: no variable with value reference {UNKNOWN}"
        assert stderr.splitlines() == [f"[{model}] logStatusError (3): {text}"]
    code, lines, _, stderr = run_calls(calls_host, extracted["Imu"], "setup", resources=False)
    assert (code, lines) == (1, ["instantiate NULL"]), stderr[-2000:]
    text = "Imu: fmuResourceLocation is NULL (the URI of the FMU's resources folder is needed)"
    assert stderr.splitlines() == [f"FMU {text}", f"[calls] logStatusError (3): {text}"]


def test_a_restored_fmu_state_brings_back_its_mode(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    calls = ["setup", "enter", "exit", "step", "getstate", "reset", "step", "setstate", "step"]
    code, lines, logged, stderr = run_calls(calls_host, extracted["Imu"], *calls, "freestate")
    assert code == 0, stderr[-2000:]
    assert [ln.split()[1] for ln in lines] == ["0"] * 6 + ["3", "0", "0", "0"]
    assert logged == ["Imu: fmi2DoStep before initialization or after termination"]


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
@pytest.mark.parametrize(
    ("start", "accepted"),
    [
        ("0.0020000000000001", True),  # a host's float rounding: within the tolerance
        ("0.001", False),  # the last step repeated without restoring a state
        ("0.003", False),  # a step skipped
        ("0.0020001", False),  # 0.1 us off: far beyond rounding
    ],
)
def test_a_step_starts_at_the_instances_time_in_both_twins(
    calls_host: Path, extracted: dict[str, Path], native_imu: Path, start: str, accepted: bool
) -> None:
    # Two steps bring the instance to 2 ms; the third starts at `start`.
    calls = ["setup", "enter", "exit", "step", "step", f"stepfrom:{start}", "step"]
    native = native_imu
    twin = run_calls(calls_host, native, *calls)
    ours = run_calls(calls_host, extracted["Imu"], *calls)
    assert twin[0] == ours[0] == 0, ours[3][-2000:]
    expected = ["0"] * 6 + ["0"] if accepted else ["0"] * 5 + ["2", "2"]
    assert [ln.split()[1] for ln in ours[1]] == [ln.split()[1] for ln in twin[1]] == expected
    if accepted:
        assert ours[2] == twin[2] == []
    else:
        at = f"invalid step t = {start} s: the instance is at 0.002 s"
        assert twin[2] == [
            f"ImuNative: {at}",
            "ImuNative: not stepped, instance failed before this step",
        ]
        assert ours[2] == [
            f"Imu do_step at t = {float(start)!r} s: ValueError: {at}",
            "Imu: not stepped, instance failed before this step",
        ]


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
def test_the_start_time_does_not_move_once_the_instance_steps_in_both_twins(
    calls_host: Path, extracted: dict[str, Path], native_imu: Path
) -> None:
    # A second fmi2SetupExperiment would move the instance's time back to 0 s, and a
    # repeated step from there would pass unnoticed; a second initialization would build
    # the model anew at its start: both refused, the instance steps on from 1 ms.
    calls = ["setup", "enter", "exit", "step", "setup", "enter", "stepfrom:0.001"]
    calls += ["terminate", "setup", "enter"]
    native = native_imu
    twin = run_calls(calls_host, native, *calls)
    ours = run_calls(calls_host, extracted["Imu"], *calls)
    assert twin[0] == ours[0] == 0, ours[3][-2000:]
    expected = ["0", "0", "0", "0", "3", "3", "0", "0", "3", "3"]
    assert [ln.split()[1] for ln in ours[1]] == [ln.split()[1] for ln in twin[1]] == expected
    refusals = [
        "fmi2SetupExperiment after initialization",
        "fmi2EnterInitializationMode once initialized",
    ]
    assert twin[2] == [f"ImuNative: {r}" for r in refusals] * 2
    assert ours[2] == [f"Imu: {r}" for r in refusals] * 2


def test_an_fmu_state_the_model_description_does_not_offer_is_refused(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # The MPC's OSQP workspace cannot be copied: canGetAndSetFMUstate="false".
    code, lines, logged, stderr = run_calls(
        calls_host, extracted["MpcController"], "setup", "enter", "exit", "getstate", "step"
    )
    assert code == 0, stderr[-2000:]
    assert lines[3:] == ["getstate 3", "step 0"]
    assert logged == ["MpcController: fmi2GetFMUstate is not supported"]


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
@pytest.mark.parametrize("logger", [True, False])
def test_the_refusals_are_the_native_twins(
    calls_host: Path, extracted: dict[str, Path], logger: bool, native_imu: Path
) -> None:
    native = native_imu
    python = extracted["Imu"]
    assert refs(native) == refs(python)
    vr = refs(python)
    calls = [
        "step",
        "exit",
        "setup",
        "enter",
        f"getreal:{UNKNOWN}",
        f"setreal:{vr['acc_noise']}=0.01",
        "exit",
        f"setreal:{vr['omega']}=0.2",
        f"setinteger:{vr['seed']}=3",  # fixed by now: ignored with a warning
        f"getinteger:{vr['gyro']}",
        f"setreal:{vr['sample']}=1",
        f"setinteger:{vr['acc_x']}=1",
        "getstring:0",
        "setboolean:0=1",
        *STEPS,
        "getstate",
        "statesize",
        f"getreal:{vr['gyro']}",
        "terminate",
        "step",
    ]
    twin = run_calls(calls_host, native, *calls, logger=logger)
    ours = run_calls(calls_host, python, *calls, logger=logger)
    assert twin[0] == ours[0] == 0, ours[3][-2000:]
    status = [ln.split()[1] for ln in ours[1]]
    assert status == [ln.split()[1] for ln in twin[1]]
    assert status.count("3") == 10
    assert len(ours[2]) == (10 if logger else 0)
    assert ours[2] == [m.replace("ImuNative", "Imu", 1) for m in twin[2]]
    warned = [[ln for ln in run[3].splitlines() if ln.startswith(WARNED)] for run in (ours, twin)]
    assert warned[0] == [m.replace("ImuNative", "Imu", 1) for m in warned[1]]
    assert len(warned[0]) == (1 if logger else 0)
    assert bool(ours[3]) is bool(twin[3]) is logger  # without a logger: nothing on stderr


def test_a_parameter_out_of_range_fails_exit_with_its_message_with_logging_off(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    vr = refs(extracted["Imu"])
    calls = ["setup", "enter", f"setreal:{vr['dropout_prob']}=1.5", "exit", "step", "terminate"]
    code, lines, logged, stderr = run_calls(calls_host, extracted["Imu"], *calls)
    assert code == 0, stderr[-2000:]
    assert [ln.split()[1] for ln in lines] == ["0", "0", "0", "3", "3", "0"]
    assert logged == [
        "Imu initialization: ValueError: ImuParams.dropout_prob = 1.5 is out of range: "
        "accepted >= 0.0 and <= 1.0",
        "Imu: fmi2DoStep before initialization or after termination",
    ]
    assert stderr.splitlines() == [LOGGED + m for m in logged]


@pytest.mark.skipif(skip_reason() is not None, reason=str(skip_reason()))
def test_after_a_refused_parameter_initialization_is_tried_again_as_the_native_twins(
    calls_host: Path, extracted: dict[str, Path], native_imu: Path
) -> None:
    native = native_imu
    vr = refs(extracted["Imu"])
    calls = ["setup", "enter", f"setreal:{vr['acc_noise']}=-1", "exit", "step"]
    calls += [f"setreal:{vr['acc_noise']}=0.02", "exit", "step", "terminate"]
    twin = run_calls(calls_host, native, *calls)
    ours = run_calls(calls_host, extracted["Imu"], *calls)
    assert twin[0] == ours[0] == 0, ours[3][-2000:]
    status = [ln.split()[1] for ln in ours[1]]
    assert status == [ln.split()[1] for ln in twin[1]]
    assert status == ["0", "0", "0", "3", "3", "0", "0", "0", "0"]


NOT_FINITE = (
    "Imu do_step at t = 0.0 s: ValueError: Imu: input omega = nan at t = 0.000000 s is not finite"
)
"""The adapter's error message for the first step with omega = nan."""


def test_with_logging_off_the_warnings_and_errors_reach_the_host(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # A call that returns fmi2Warning or fmi2Error has called the logger (FMI 2.0, the
    # status codes), as the native FMUs do.
    vr = refs(extracted["Imu"])
    late = f"setinteger:{vr['seed']}=3"  # a warning: the parameter is fixed by now
    calls = ["setup", "enter", "exit", late, f"setreal:{vr['omega']}=nan", "step", "terminate"]
    warning = WARNED + "Imu: parameter seed is fixed after initialization"
    for logging_on in (False, True):
        code, lines, _, stderr = run_calls(
            calls_host, extracted["Imu"], *calls, logging_on=logging_on
        )
        assert code == 0, stderr[-2000:]
        assert [ln.split()[1] for ln in lines] == ["0", "0", "0", "1", "0", "2", "0"]
        assert stderr.splitlines() == [warning, LOGGED + NOT_FINITE]


def test_the_interface_doc_names_every_status_that_reaches_a_host_with_logging_off(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # docs/interface.md: "The messages of status ... reach the host's logger whether or
    # not the host turned logging on": a warning and an error, with logging off.
    text = " ".join(interface_markdown().split())
    said = re.search(r"The messages of status (.+?) reach the host's logger whether or not", text)
    assert said is not None
    documented = set(re.findall(r"fmi2(\w+)", said.group(1)))
    vr = refs(extracted["Imu"])
    calls = ["setup", "enter", "exit", f"setinteger:{vr['seed']}=3", f"getreal:{UNKNOWN}"]
    code, _, _, stderr = run_calls(calls_host, extracted["Imu"], *calls)
    assert code == 0, stderr[-2000:]
    names = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
    received = {names[int(s)] for s in re.findall(r"^\[calls\] \w+ \((\d)\): ", stderr, re.M)}
    assert received == {"Warning", "Error"}
    assert received <= documented, f"received {received}, documented {documented}"


def test_the_hosts_categories_hold_back_no_warning_or_error(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    # Each fixed parameter set in Step Mode is a warning naming it, whatever the switch
    # and the categories.
    vr = refs(extracted["Imu"])
    calls = ["setup", "enter", "exit"]
    calls += ["debug:1=logStatusError", f"setreal:{vr['acc_noise']}=0.1"]
    calls += ["debug:1=logAll,logStatusWarning", f"setreal:{vr['gyro_noise']}=0.1"]
    calls += ["debug:0=logStatusWarning", f"setreal:{vr['latency_s']}=0.1"]
    calls += ["debug:1", f"setreal:{vr['acc_offset_x']}=0.1"]
    calls += ["debug:1=logStatusWarning", f"setreal:{vr['omega']}=nan", "step"]
    code, lines, _, stderr = run_calls(calls_host, extracted["Imu"], *calls, logging_on=True)
    assert code == 0, stderr[-2000:]
    sets = [k for k, call in enumerate(calls) if call.startswith("setreal:")][:-1]
    expected = ["1" if k in sets else "0" for k in range(len(calls) - 1)] + ["2"]
    assert [ln.split()[1] for ln in lines] == expected
    assert stderr.splitlines() == [
        *(
            WARNED + f"Imu: parameter {name} is fixed after initialization"
            for name in ("acc_noise", "gyro_noise", "latency_s", "acc_offset_x")
        ),
        LOGGED + NOT_FINITE,
    ]


def test_a_tunable_value_refused_in_step_mode_is_an_error_and_keeps_the_old_one(
    calls_host: Path, extracted: dict[str, Path]
) -> None:
    notch = refs(extracted["CameraOnlyEstimator"])["notch_hz"]
    get = f"getreal:{notch}"
    calls = ["setup", "enter", "exit", get, f"setreal:{notch}=-1", get, f"setreal:{notch}=2.5", get]
    code, lines, logged, stderr = run_calls(
        calls_host, extracted["CameraOnlyEstimator"], *calls, "step"
    )
    assert code == 0, stderr[-2000:]
    assert lines[3].startswith(f"{get} 0 ")  # the value before
    assert lines[4:] == [
        f"setreal:{notch}=-1 3",
        lines[3],
        f"setreal:{notch}=2.5 0",
        f"{get} 0 2.5",
        "step 0",
    ]
    assert logged == [
        "CameraOnlyEstimator: CameraOnlyParams.notch_hz = -1.0 Hz is out of range: accepted >= 0.0"
    ]

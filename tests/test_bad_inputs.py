"""Bad inputs a new user meets in values, system structures and the command line: each
is refused with one line naming the culprit (``bad_input_cases.check_refused``).

Every case runs the command line in process and asserts the exit status, that the one
line on stderr names the file, element and value at fault, and that no traceback is
printed. The scenario cases stop before any FMU steps: no results.csv is written.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from bad_input_cases import (
    SSD_FILE,
    STOP,
    Case,
    Inputs,
    _param,
    a_file,
    archive_ssv,
    good_folder,
    refusal_test,
    run_args,
    run_fmu,
    ssd,
    ssv,
)
from test_bad_inputs_analyze import ANALYZE_CASES
from test_bad_inputs_archives import ARCHIVE_CASES

from capsule_cosim.harness import workspace
from capsule_cosim.harness.cli.main import main

CASES = [
    # .ssv values
    Case(
        "ssv-duplicate-parameter",
        ssv(
            "driver",
            _param("tau_c", "0.03"),
            _param("tau_c", "0.03") + "\n    </ssv:Parameter>\n    " + _param("tau_c", "0.5"),
        ),
        run_args(),
        2,
        ("driver.ssv", "parameter tau_c", "given twice", "'0.03'", "'0.5'"),
    ),
    Case(
        "ssv-below-exclusive-minimum",
        ssv("driver", _param("tau_c", "0.03"), _param("tau_c", "0.0")),
        run_args(),
        2,
        ("driver.ssv", "component driver", "parameter tau_c", "value 0.0", "minimum"),
    ),
    Case(
        "ssv-negative",
        ssv("driver", _param("coil_r", "6.1"), _param("coil_r", "-6.1")),
        run_args(),
        2,
        ("driver.ssv", "parameter coil_r", "value -6.1"),
    ),
    Case(
        "ssv-above-maximum",
        ssv("plant", _param("theta0", "0.0"), _param("theta0", "2.0")),
        run_args(),
        2,
        ("plant.ssv", "parameter theta0", "value 2.0", "maximum"),
    ),
    Case(
        "ssv-integer-below-minimum",
        ssv("imu", _param("seed", "1", "Integer"), _param("seed", "-1", "Integer")),
        run_args(),
        2,
        ("imu.ssv", "parameter seed", "value -1"),
    ),
    Case(
        "ssv-zero-rate",
        ssv("imu", _param("rate_hz", "50.0"), _param("rate_hz", "0")),
        run_args(),
        2,
        ("imu.ssv", "parameter rate_hz", "value 0"),
    ),
    Case(
        "ssv-restitution-over-one",
        ssv("plant", _param("restitution", "0.2"), _param("restitution", "1.5")),
        run_args(),
        2,
        ("plant.ssv", "parameter restitution", "value 1.5"),
    ),
    Case(
        "ssv-nan",
        ssv("plant", _param("alpha", "1.0"), _param("alpha", "NaN")),
        run_args(),
        2,
        ("plant.ssv", "parameter alpha", "not finite"),
    ),
    Case(
        "ssv-not-a-number",
        ssv("plant", _param("alpha", "1.0"), _param("alpha", "one")),
        run_args(),
        2,
        ("plant.ssv", "SSP 1.0 schema", "'one'"),
    ),
    Case(
        "ssv-output-given-a-value",
        ssv("plant", _param("alpha", "1.0"), _param("theta", "1.0")),
        run_args(),
        2,
        ("plant.ssv", "parameter theta", "output"),
    ),
    Case(
        "ssv-integer-for-real-type",
        ssv("imu", _param("seed", "1", "Integer"), _param("seed", "1.5")),
        run_args(),
        2,
        ("imu.ssv", "parameter seed", "type mismatch"),
    ),
    Case(
        "ssv-cross-check-at-set-up",
        ssv("plant", _param("theta_min", "0.0"), _param("theta_min", "2.0")),
        run_args(),
        2,
        ("component plant", "set-up", "theta_min must be below theta_max"),
    ),
    Case(
        "ssv-start-beyond-a-stop",
        ssv(  # each value in its range, the start beyond the upper stop
            "plant",
            _param("theta_max", "1.5707963267948966")
            + "\n    </ssv:Parameter>\n    "
            + _param("theta0", "0.0"),
            _param("theta_max", "1.0") + "\n    </ssv:Parameter>\n    " + _param("theta0", "1.25"),
        ),
        run_args(),
        2,
        ("component plant", "set-up", "theta0 = 1.25 rad is outside the stops"),
    ),
    Case(
        "ssv-bound-twice",
        ssd(
            '<ssd:ParameterBinding source="resources/driver.ssv"/>',
            '<ssd:ParameterBinding source="resources/driver.ssv"/>\n          <ssd:ParameterBinding source="resources/driver.ssv"/>',
        ),
        run_args(),
        2,
        ("driver.ssv", "parameter tau_c", "given again"),
    ),
    # the system structure
    Case(
        "ssd-nested-ssp-definition",
        ssd(
            'name="imu" type="application/x-fmu-sharedlibrary"',
            'name="imu" type="application/x-ssp-definition"',
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "application/x-ssp-definition", "not supported"),
    ),
    Case(
        "ssd-ssp-package",
        ssd(
            'name="camera" type="application/x-fmu-sharedlibrary"',
            'name="camera" type="application/x-ssp-package"',
        ),
        run_args(),
        2,
        (SSD_FILE, "component camera", "application/x-ssp-package"),
    ),
    Case(
        "ssd-duplicate-component",
        ssd('<ssd:Component name="camera"', '<ssd:Component name="imu"'),
        run_args(),
        2,
        (SSD_FILE, "component imu", "duplicate component name"),
    ),
    Case(
        "ssd-unknown-record",
        ssd('<cc:Record variable="plant.omega"/>', '<cc:Record variable="plant.omegax"/>'),
        run_args(),
        2,
        (SSD_FILE, "plant.omegax", "no variable"),
    ),
    Case(
        "ssd-record-step-zero",
        ssd('recordStep="0.001"', 'recordStep="0"'),
        run_args(),
        2,
        (SSD_FILE, "recordStep", "not positive"),
    ),
    Case(
        "ssd-unknown-source-component",
        ssd(
            'startElement="imu" startConnector="gyro"', 'startElement="imux" startConnector="gyro"'
        ),
        run_args(),
        2,
        (SSD_FILE, "no component 'imux'"),
    ),
    Case(
        "ssd-missing-ssv",
        ssd('source="resources/camera.ssv"', 'source="resources/kamera.ssv"'),
        run_args(),
        2,
        (SSD_FILE, "component camera", "kamera.ssv", "missing"),
    ),
    Case(
        "ssd-ssv-leaves-archive",
        ssd('source="resources/camera.ssv"', 'source="../camera.ssv"'),
        run_args(),
        2,
        (SSD_FILE, "component camera", "../camera.ssv"),
    ),
    Case(
        "ssd-stop-before-start",
        ssd('startTime="0.0" stopTime="20.0"', 'startTime="20.0" stopTime="5.0"'),
        run_args(),
        2,
        (SSD_FILE, "DefaultExperiment stopTime 5.0 s", "startTime 20.0 s"),
    ),
    Case(
        "ssd-parameter-mapping",
        ssd(
            '<ssd:ParameterBinding source="resources/plant.ssv"/>',
            '<ssd:ParameterBinding source="resources/plant.ssv">'
            '<ssd:ParameterMapping source="resources/plant.ssm"/></ssd:ParameterBinding>',
        ),
        run_args(),
        2,
        (SSD_FILE, "component plant", "ParameterMapping is not supported"),
    ),
    Case(
        "ssd-binding-prefix",
        ssd(
            '<ssd:ParameterBinding source="resources/imu.ssv"/>',
            '<ssd:ParameterBinding source="resources/imu.ssv" prefix="imu."/>',
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "prefix 'imu.'", "not supported"),
    ),
    # the command line
    Case(
        "stop-time-not-after-start",
        good_folder,
        run_args("inprocess", "--stop-time", "0"),
        2,
        ("stop time 0",),
    ),
    Case(
        "stop-time-garbage",
        good_folder,
        run_args("inprocess", "--stop-time", "soon"),
        2,
        ("--stop-time soon",),
    ),
    Case(
        "stop-time-absurd",
        good_folder,
        run_args("inprocess", "--stop-time", "1e9"),
        2,
        ("stop time 1e+09 s", "h of wall time", "--yes"),
    ),
    Case(
        "step-timeout-zero",
        good_folder,
        run_args("inprocess", "--step-timeout", "0"),
        2,
        ("--step-timeout 0",),
    ),
    Case(
        "step-timeout-nan",
        good_folder,
        run_args("inprocess", "--step-timeout", "nan"),
        2,
        ("--step-timeout nan",),
    ),
    Case(
        "isolate-in-process",
        good_folder,
        run_args("inprocess", "--isolate"),
        2,
        ("--isolate", "--backend fmu"),
    ),
    Case(
        "out-is-a-file",
        a_file,
        lambda p, i: ["run", str(i.sources), "--backend", "inprocess", "--out", str(p), *STOP],
        2,
        ("--out", str(Path("taken")), "is a file"),
    ),
    Case(
        "out-under-a-file",
        a_file,
        lambda p, i: [
            "run",
            str(i.sources),
            "--backend",
            "inprocess",
            "--out",
            str(p / "sub"),
            *STOP,
        ],
        2,
        ("--out", "taken/sub", "cannot write"),
    ),
    Case(
        "out-unwritable",
        good_folder,
        lambda p, i: [
            "run",
            str(p),
            "--backend",
            "inprocess",
            "--out",
            "/proc/capsule-cosim-out",
            *STOP,
        ],
        2,
        ("--out /proc/capsule-cosim-out", "cannot write"),
    ),
    Case("no-such-scenario-path", lambda i: i.tmp / "nowhere.ssp", run_args(), 2, ("nowhere.ssp",)),
    Case(
        "stop-time-off-the-base-step",
        good_folder,
        run_args("inprocess", "--stop-time", "0.0105"),
        2,
        ("stop time 0.0105 s", "base steps of 0.001 s"),
    ),
    Case(
        "param-rate-not-positive",
        good_folder,
        run_args("inprocess", "--param", "camera.frame_rate_hz=-5"),
        2,
        ("--param camera.frame_rate_hz=-5", "value -5", "minimum > 0", "camera.frame_rate_hz"),
    ),
    Case(
        "param-rate-beyond-the-base-step",
        good_folder,
        run_args("inprocess", "--param", "camera.frame_rate_hz=1e12"),
        2,
        ("component camera", "frame_rate_hz = 1e+12 Hz", "at most 1000 Hz"),
    ),
    Case(
        "param-rate-beyond-the-horizon",
        good_folder,
        run_args("inprocess", "--param", "controller.rate_hz=1000"),
        2,
        ("component controller: rate_hz = 1000 Hz", "N_p = 2000", "<= 200"),
    ),
    Case(
        "param-digits-grouped-as-in-python",
        good_folder,
        run_args("inprocess", "--param", "plant.alpha=1_0"),
        2,
        ("--param plant.alpha=1_0", "'1_0'"),
    ),
    Case(
        "param-integer-beyond-32-bits",
        good_folder,
        run_args("inprocess", "--param", "camera.seed=4294967301"),
        2,
        ("--param camera.seed=4294967301", "FMI Integer's range"),
    ),
    Case(
        "param-on-a-connected-input",
        good_folder,
        run_args("inprocess", "--param", "camera.theta=1"),
        2,
        ("--param camera.theta=1", "connected from plant.theta"),
    ),
    Case(
        "build-unknown-component",
        good_folder,
        lambda p, i: ["build", "NoSuchModel", "--no-ssp", "--dest", str(i.tmp / "fmus")],
        2,
        ("no component named NoSuchModel", "MpcController"),
    ),
    Case(
        "build-dest-under-a-file",
        a_file,
        lambda p, i: ["build", "Camera", "--no-ssp", "--dest", str(p / "fmus")],
        2,
        ("--dest", "taken/fmus", "cannot write there", "Not a directory"),
    ),
    Case(
        "sweep-dashboard-address",
        good_folder,
        lambda p, i: [
            "sweep",
            "spec.toml",
            "--out",
            str(i.tmp / "s"),
            "--dashboard-address",
            "x:y",
        ],
        2,
        ("--dashboard-address 'x:y'", "PORT"),
    ),
    Case(
        "sweep-stability-map-missing",
        good_folder,
        lambda p, i: ["sweep", "x.toml", "--out", str(i.tmp / "s"), "--stability-map", "none.csv"],
        2,
        ("--stability-map none.csv", "no such file"),
    ),
    Case(
        "build-scenarios-missing",
        good_folder,
        lambda p, i: ["build", "--scenarios", str(i.tmp / "none"), "--dest", str(i.tmp / "b")],
        2,
        ("--scenarios", "none: no such folder"),
    ),
    Case(
        "swap-step-negative",
        good_folder,
        lambda p, i: [
            *("swap", str(i.archive), "--slot", "camera", "--step", "-1"),
            *("--fmu", str(workspace.fmu_dir() / "Camera.fmu"), "--out", str(i.tmp / "n.ssp")),
        ],
        2,
        ("--step -1", "must be positive"),
    ),
    Case(
        # the folder of --out is a file: refused before the scenario is loaded
        "swap-out-under-a-file",
        a_file,
        lambda p, i: [
            *("swap", str(i.archive), "--slot", "camera"),
            *("--fmu", str(workspace.fmu_dir() / "Camera.fmu"), "--out", str(p / "x.ssp")),
        ],
        2,
        ("--out", "taken/x.ssp: its folder", "is a file, not a folder"),
    ),
    Case(
        "swap-out-a-folder",
        lambda i: (i.tmp / "d.ssp").mkdir() or i.tmp,
        lambda p, i: [
            *("swap", str(i.archive), "--slot", "camera"),
            *("--fmu", str(workspace.fmu_dir() / "Camera.fmu"), "--out", str(p / "d.ssp")),
        ],
        2,
        ("--out", "d.ssp: is a folder, not a .ssp file"),
    ),
    Case(
        "peer-estimator-out-under-a-file",
        a_file,
        lambda p, i: [
            "peer",
            "--role",
            "estimator",
            "--listen",
            "127.0.0.1:50999",  # refused before it listens: the port stays free
            "--out",
            str(p / "x"),
        ],
        2,
        ("taken/x", "Not a directory"),
    ),
    *(
        Case(
            f"{args[0]}-out-under-a-file",
            a_file,
            lambda p, i, args=args: [*args, "--out", str(p / "x")],
            2,
            ("--out", "taken/x", "cannot write there", "Not a directory"),
        )
        for args in (
            ("robustness", "--only", "substep"),
            ("analyze",),
            ("bench", "--quick"),
            ("reproduce",),
            ("sweep", str(workspace.SOURCE_ROOT / "sweeps" / "rates.toml")),
        )
    ),
    Case(
        "reproduce-stops-before-control-starts",
        lambda i: i.tmp,
        lambda p, i: ["reproduce", "--stop-time", "0.5", "--out", str(p / "r")],
        2,
        ("--stop-time 0.5", "control starts at 1 s"),
    ),
    Case(
        "reproduce-projected-over-an-hour",
        lambda i: i.tmp,
        lambda p, i: ["reproduce", "--stop-time", "1e7", "--jobs", "1", "--out", str(p / "r")],
        2,
        ("--stop-time 1e+07", "h of wall time on 1 worker(s); add --yes to run it"),
    ),
    Case(
        "cache-variable-names-a-file",
        lambda i: (i.monkeypatch.setenv(workspace.CACHE_ENV, str(a_file(i))), i.tmp)[1],
        lambda p, i: ["build", "--no-ssp"],
        2,
        ("CAPSULE_COSIM_CACHE=", "taken'", "not a folder"),
    ),
    Case(
        "check-slot-of-a-folder",
        lambda i: i.tmp,
        lambda p, i: ["check-slot", str(p), "--slot", "controller"],
        2,
        ("FMU ", "not a file"),
    ),
    Case(
        "rt-factor-without-realtime",
        good_folder,
        run_args("inprocess", "--rt-factor", "2"),
        2,
        ("--rt-factor needs --realtime",),
    ),
    Case(
        "peer-controller-records-nothing",
        good_folder,
        lambda p, i: ["peer", "--role", "controller", "--listen", "127.0.0.1:0", "--out", "o"],
        2,
        ("--out applies to --role estimator",),
    ),
    Case(
        "peer-estimator-runs-no-other-scenario",
        good_folder,
        lambda p, i: [
            *("peer", "--role", "estimator", "--listen", "127.0.0.1:50199"),
            *("--scenario", "mpc_cam30_0to30", "--timeout", "1", "--out", str(i.tmp / "o")),
        ],
        2,
        ("--scenario applies to --role controller", "labview_mpc_ekf_cam1_0to30"),
    ),
    Case(
        "peer-listens-past-its-timeout",
        good_folder,
        lambda p, i: [
            *("peer", "--role", "controller", "--listen", "127.0.0.1:0"),
            *("--timeout", "0.3", "--sessions", "1", "--scenario", str(i.archive)),
        ],
        1,
        ("no peer connected to 127.0.0.1:", "within 0.3 s (--timeout)"),
    ),
]


test_bad_input_is_one_line_naming_the_culprit = refusal_test(CASES)


def test_an_unwritable_build_output_is_named_with_the_folder_that_moves_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # As root a chmod does not stop this process: the refusal is made where the build
    # outputs are written, as a read-only cache would refuse it.
    cache = tmp_path / "cache"
    monkeypatch.setenv(workspace.CACHE_ENV, str(cache))

    def refused(*_: object, **__: object) -> None:
        raise PermissionError(13, "Permission denied", str(cache / "fmus" / "Imu.fmu"))

    monkeypatch.setattr("capsule_cosim.harness.fmu.build.build_fmus", refused)
    monkeypatch.setattr("capsule_cosim.harness.scenarios.resolve.build_fmus", refused)
    rc = main(["run", "mpc_cam30_0to30", "--out", str(tmp_path / "o"), "--stop-time", "1"])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert line == (
        f"capsule-cosim run: error: {cache / 'fmus' / 'Imu.fmu'}: Permission denied (the "
        f"build outputs are in {cache.resolve()}; CAPSULE_COSIM_CACHE may name another folder)"
    )
    assert workspace.build_output_hint(str(tmp_path / "elsewhere")) == ""


def test_there_are_at_least_forty_cases() -> None:
    every = CASES + ARCHIVE_CASES + ANALYZE_CASES
    assert len(every) >= 40
    assert len({c.id for c in every}) == len(every)


def test_a_value_an_fmu_refuses_at_initialisation_is_named_with_its_reason(
    bad_input_base: tuple[Path, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A cross-check of two parameters, which no declared range expresses, is the FMU's
    to make: the run stops during set-up, before any step, with the FMU's own reason
    (which the Python FMU logs as an error and answers with fmi2OK)."""
    inputs = Inputs(*bad_input_base, tmp_path, monkeypatch)
    path = archive_ssv("plant", _param("theta_min", "0.0"), _param("theta_min", "2.0"))(inputs)
    rc = main(run_fmu()(path, inputs))
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err, err
    (line,) = err.strip().splitlines()
    assert "component plant failed during set-up" in line
    assert not (tmp_path / "out" / "results.csv").exists()
    assert (
        "CapsulePlant initialization: ValueError: PlantParams: theta_min must be below theta_max"
        in line
    )


def test_a_target_beyond_the_table_given_for_the_run_stops_its_set_up(
    bad_input_base: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """114.6 deg lies beyond the FE table (0-90 deg): a target known before the run is
    refused before its first step, with no warning of the table's clamp before the line."""
    out = tmp_path / "out"
    args = ["run", str(bad_input_base[0]), "--backend", "inprocess", "--out", str(out)]
    rc = main([*args, "--stop-time", "1.5", "--param", "controller.theta_ref=2.0"])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert "component controller failed during set-up" in line
    assert "theta_ref = 114.59 deg at t = 0.000000 s is beyond the coils' reach" in line
    assert not (out / "results.csv").exists()


def test_a_target_beyond_the_table_set_during_the_run_stops_it_at_control_start(
    bad_input_base: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Set by an event at 0.5 s, the target is refused when the controller first reads
    it, and the second of results before it is kept."""
    folder = tmp_path / "late_target"
    shutil.copytree(bad_input_base[0], folder)
    ssd = folder / "SystemStructure.ssd"
    record = '<cc:Record variable="driver.i4"/>'
    event = '<cc:Event time="0.5" action="set" variable="controller.theta_ref" value="2.0"/>'
    ssd.write_text(ssd.read_text().replace(record, record + event, 1))
    out = tmp_path / "out"
    args = ["run", str(folder), "--backend", "inprocess", "--out", str(out)]
    rc = main([*args, "--stop-time", "1.5"])
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert "theta_ref = 114.59 deg at t = 1.000000 s is beyond the coils' reach" in line
    rows = (out / "results.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) == pytest.approx(1.0)

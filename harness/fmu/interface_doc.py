"""The FMU interface contract, ``docs/interface.md``, generated from the component registry.

Every FMU's variables (name, causality, variability, type, unit, description, default)
come from the registry's port and parameter declarations; the closing sections state
what a host needs and how failures are signalled. ``capsule-cosim build --doc`` writes
it, and ``tests/test_fmu_interface.py`` checks that the committed file is up to date.
"""

from __future__ import annotations

from pathlib import Path

from capsule_cosim.harness.fmu.build import SCRIPTS
from capsule_cosim.harness.workspace import SOURCE_ROOT

HOST_REQUIREMENTS = """## Importing the Python FMUs in a host that is not Python

The FMUs above run Python 3.11 code in the importer's process through pythonfmu's
loader, `binaries/linux64/libpythonfmu-export.so`. The FMU's own binary,
`binaries/linux64/<Model>.so` (`harness/fmu/c/python_loader.c`), loads the libpython
of the Python that built the FMU where the process holds no interpreter yet (first its
path, then its file name on the loader's search path; the one at its path gets that
Python's home unless the host sets `PYTHONHOME`, whatever `python3` comes first on the
host's `PATH`), then pythonfmu's loader, and forwards every FMI function to it. It
checks value references, types, the GUID and the mode as the native FMUs do, against the
model description's variables as the build writes them into
`resources/capsule_cosim_variables.txt`: an unknown value reference, one of another type,
an output set or an fmi2DoStep outside Step Mode returns fmi2Error with one message at
`logStatusError` in the native FMUs' words, the instance staying usable, and a wrong GUID
or a NULL `fmuResourceLocation` fails fmi2Instantiate (a NULL instance name is the
model's, as in the native FMUs). The messages of status fmi2Warning, fmi2Error or
fmi2Fatal reach the host's logger whether or not the host turned logging on, as the
native FMUs send theirs; the others only with logging on
(`loggingOn` in fmi2Instantiate, or fmi2SetDebugLogging, whose list of categories, if
not empty, selects them). The build also records that Python's version and site-packages
folders (`resources/capsule_cosim_build.json`); in a host that is not Python, the FMU
adds the recorded folders that exist to its interpreter's path, after the interpreter's
own. A Python host (FMPy, this project's master) needs nothing more, and neither does
a C or C++ host on the machine that built the FMU. Elsewhere a C or C++ host needs
`PYTHONPATH` naming a Python 3.11 site-packages that holds numpy, scipy, osqp, daqp and
filterpy (the FMU stores the components and pythonfmu itself). Else fmi2Instantiate
returns NULL and writes one line on stderr, such as
`FMU Imu: cannot import osqp (No module named 'osqp'); set PYTHONPATH to a Python 3.11
site-packages holding numpy, scipy, osqp, daqp, filterpy`.

On another machine, where that libpython is neither at the build's path nor on the
search path, fmi2Instantiate returns NULL with one line on stderr (and to the host's
logger) naming the library; a libpython3.11 preloaded there
(`LD_PRELOAD=$(python3.11 -c 'import sysconfig; print(sysconfig.get_config_var("LIBDIR"))')/libpython3.11.so.1.0`)
or linked into the host is used as it is. An FMU built where no C compiler was
installed ships pythonfmu's loader alone as `<Model>.so`, and its host must preload
libpython so (else dlopen fails with `undefined symbol: _Py_NoneStruct`); such an FMU
checks none of the calls above, and sends no message at all to a host that did not turn
logging on.

The first fmi2Instantiate starts the interpreter; it stops when the host process exits
(`exit` or a return from `main`), before the static destructors of the Python extension
modules and of the loader itself, so the host may simply exit after fmi2FreeInstance,
with its own exit code. A Python host (FMPy) exits cleanly the same way.
Both libraries stay mapped until then (`dlclose` does not unload them).
`tests/test_c_host_python.py` runs each FMU in the C host `tests/c_host/host.c` in ten
fresh processes with `PYTHONPATH` alone, each of which must exit with code 0, and two
of them with no Python or loader setting at all.

Tools without an embedded Python can use the Python-free FMUs of the plant, the current
drivers, the IMU and the camera instead: `capsule-cosim build --native` builds
`CapsulePlantNative`, `CurrentDriverNative`, `ImuNative` and `CameraNative` (C, no
Python in the process) with the same variables.

## Failures

A parameter outside its accepted range is refused when the model is built, in
fmi2ExitInitializationMode, with fmi2Error and one message at category `logStatusError`
naming the component, the parameter, its value and the accepted range, sent whether or
not logging is on; so is a start value of an input that no step could accept (a
controller's `theta_ref` beyond the coils' reach). The instance stays in Initialization
Mode: fmi2DoStep is refused with fmi2Error, and fmi2ExitInitializationMode may be called
again after other values are set. A value of a tunable parameter refused between steps
is fmi2Error from fmi2SetReal or fmi2SetInteger, with its message, and the old value is
kept. A Python FMU built without a C compiler (pythonfmu's loader alone as its binary)
logs the same messages but returns fmi2OK from these calls, because pythonfmu's loader
turns any Python exception into fmi2Fatal, after which fmi2Terminate can crash the host;
it sends them only to a host that turned logging on, and such an instance answers its
first fmi2DoStep with fmi2Discard. This package's master reads an error message logged
in these calls as their failure, as it reads fmi2Error: a refused parameter stops the
run before its first step.
A step that fails (an input that is not finite, an exception in the model) returns
fmi2Discard with the reason logged, and every later fmi2DoStep returns fmi2Discard with
"not stepped, instance failed before this step"; the instance can still be terminated
and freed. A host checks the status of fmi2DoStep: FMPy's `simulate_fmu` ends the
result at a discarded step without raising, so its last time shows where it stopped,
and its `logger` receives the reason.
"""
"""The host-requirements section closing ``docs/interface.md``."""


def interface_markdown() -> str:
    """The interface contract of every FMU as Markdown, generated from the registry.

    Returns
    -------
    str
        Text of ``docs/interface.md``.
    """
    from capsule_cosim.components.registry import COMPONENTS

    lines = [
        "# FMU interface contract",
        "",
        "Generated by `capsule-cosim build --doc` from `components/registry.py`;",
        "`tests/test_fmu_interface.py` checks that this file is up to date. A model swapped",
        "in for one of these FMUs must offer the inputs and outputs that all components of",
        "its slot share, with the same names, causalities, types and units; the Integer",
        "ports are sample counters. Extra variables are allowed. `capsule-cosim check-slot`",
        "checks an FMU against a slot, `capsule-cosim swap` puts it in (`docs/extending.md`).",
        "Every FMU is FMI 2.0 co-simulation; outputs change only in `doStep` (no direct",
        "feedthrough), parameters are `fixed` (set before initialization) unless `tunable`",
        "(a timed `set` may change them between steps, checked as at initialization: a value",
        "refused keeps the old one). Sampled blocks act at exactly k/rate whatever the",
        "communication step. A step starts at the instance's time, the start time of",
        "`fmi2SetupExperiment` or the end of its last step, to the relative tolerance",
        "`STEP_START_TOLERANCE` of `fmus/capsule_fmu_description.py`; one that starts",
        "elsewhere is an invalid step: `fmi2Discard`, the reason logged, and the instance",
        "refuses further steps. The start time does not move once the instance has left",
        "Initialization Mode: `fmi2SetupExperiment` there, and a second",
        "`fmi2EnterInitializationMode`, are refused (`fmi2Error`).",
        "",
    ]
    for name, ct in COMPONENTS.items():
        block = ct.block
        rate = block.SAMPLE_RATE_ATTR
        lines += [
            f"## {name}",
            "",
            f"{ct.description} (slot: {ct.role}; script `fmus/{SCRIPTS[name]}.py`; "
            + (f"own sample rate: parameter `{rate}`)." if rate else "continuous).")
            + "",
            "",
            "| name | causality | variability | type | unit | description | default |",
            "|---|---|---|---|---|---|---|",
        ]
        out_var = "discrete" if rate else "continuous"
        for p in block.INPUTS:
            var = "discrete" if p.kind == "Integer" else "continuous"
            unit = "" if p.kind == "Integer" else p.unit
            if p.display_unit:
                unit += f" (display {p.display_unit})"
            row = [p.name, "input", var, p.kind, unit, p.description, f"{p.start:g}"]
            lines.append("| " + " | ".join(row) + " |")
        for p in block.OUTPUTS:
            var = "discrete" if p.kind == "Integer" else out_var
            unit = "" if p.kind == "Integer" else p.unit
            if p.display_unit:
                unit += f" (display {p.display_unit})"
            row = [p.name, "output", var, p.kind, unit, p.description, "calculated"]
            lines.append("| " + " | ".join(row) + " |")
        for f in ct.fmi_parameters():
            integer = f.type in ("int", int)
            unit = "" if integer else str(f.metadata.get("unit") or "1")
            if unit == "rad":
                unit += " (display deg)"
            row = [
                f.name,
                "parameter",
                ct.variability(f),
                "Integer" if integer else "Real",
                unit,
                str(f.metadata.get("description", "")).replace("|", "/"),
                f"{f.default:g}" if isinstance(f.default, float) else str(f.default),
            ]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
        contract = getattr(block, "CONTRACT", "")
        if contract:
            lines += [*contract.splitlines(), ""]
    return "\n".join(lines + HOST_REQUIREMENTS.splitlines() + [""])


def write_interface_doc(path: Path = SOURCE_ROOT / "docs" / "interface.md") -> Path:
    """Write :func:`interface_markdown` to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(interface_markdown(), encoding="utf-8")
    return path

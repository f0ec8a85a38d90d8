"""The one scenario resolver: a name or a path to a runnable, current scenario.

A scenario name (a paper scenario, or a fault scenario of :mod:`.faults`) resolves to
its archive in the workspace's archive folder (:mod:`capsule_cosim.harness.workspace`).
What is missing or stale is made first: the FMUs are built (only those whose sources
changed), and an archive is packed again when its members differ from its source
folder or from the built FMUs. When the source folders differ from what the code
generates (``components/parameters/`` changed and the sources were not written out),
the run uses sources generated into a private folder, so what runs is always what the
code says. A path is used as given.

A native-physics name (``<paper name>_native``, :mod:`.native`) resolves the same way,
to an archive with the native FMUs, which are compiled first when missing or stale; it
has no committed source folder (it is derived from its paper scenario), runs on the
FMU backend only, and where no C compiler exists it stops with one line saying so.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from capsule_cosim.harness import workspace
from capsule_cosim.harness.fmu.build import SCRIPTS, build_fmus
from capsule_cosim.harness.fmu.native import NATIVE_MODELS, build_native_fmus
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.scenarios.catalogue import (
    LABVIEW_NAME,
    SCENARIO_NAMES,
    generate_sources,
    labview_scenario,
    paper_scenario,
)
from capsule_cosim.harness.scenarios.faults import (
    FAULT_NAMES,
    fault_scenario,
    generate_fault_sources,
)
from capsule_cosim.harness.scenarios.native import NATIVE_NAMES, native_scenario
from capsule_cosim.harness.ssp import (
    SSD_NAME,
    Scenario,
    load_scenario,
    pack,
    source_files,
    write_sources,
)
from capsule_cosim.harness.workspace import SCENARIO_SOURCES, log_stderr, process_folder

KNOWN_NAMES = (*SCENARIO_NAMES, LABVIEW_NAME, *FAULT_NAMES, *NATIVE_NAMES)
"""The scenario names that resolve: the eight paper scenarios, the LabVIEW-bridged one,
the fault scenarios and the paper scenarios with native physics."""


def generated_scenario(name: str) -> Scenario:
    """The scenario the code generates for ``name`` (one of :data:`KNOWN_NAMES`)."""
    if name == LABVIEW_NAME:
        return labview_scenario()
    if name in NATIVE_NAMES:
        return native_scenario(name)
    return fault_scenario(name) if name in FAULT_NAMES else paper_scenario(name)


def generate_all_sources(dest: Path = SCENARIO_SOURCES) -> list[Path]:
    """(Re)write ``dest/<name>/`` for every generated scenario; returns the folders."""
    return [*generate_sources(dest), *generate_fault_sources(dest)]


def _folder_files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``: relative POSIX path -> content."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def stale_sources(scenario_dir: Path, names: Sequence[str] | None = None) -> list[str]:
    """Scenarios whose source folder differs from what the code generates.

    Parameters
    ----------
    scenario_dir : Path
        Folder holding ``<name>/``.
    names : sequence of str, optional
        Scenario names of :data:`KNOWN_NAMES` (default: the eight paper scenarios).

    Returns
    -------
    list of str
        The names whose ``SystemStructure.ssd`` or ``.ssv`` files are missing or differ.
    """
    out = []
    for name in names or SCENARIO_NAMES:
        folder = scenario_dir / name
        have = _folder_files(folder) if folder.is_dir() else {}
        if have != source_files(generated_scenario(name)):
            out.append(name)
    return out


def archive_is_current(source_dir: Path, archive: Path, fmu_dir: Path) -> bool:
    """Does ``archive`` hold exactly the sources of ``source_dir`` and the FMUs of ``fmu_dir``?

    Parameters
    ----------
    source_dir : Path
        ``ssp_scenarios/<name>/``.
    archive : Path
        ``ssp_scenarios/<name>.ssp``.
    fmu_dir : Path
        Folder of the built ``<Model>.fmu``.
    """
    if not archive.is_file():
        return False
    expected = _folder_files(source_dir)
    try:
        with zipfile.ZipFile(archive) as zf:
            members = set(zf.namelist())
            for member in members - set(expected):
                if not member.endswith(".fmu"):
                    return False
                fmu = fmu_dir / Path(member).name
                if not fmu.is_file() or zf.read(member) != fmu.read_bytes():
                    return False
            return all(m in members and zf.read(m) == data for m, data in expected.items())
    except (OSError, zipfile.BadZipFile):
        return False


@dataclass
class Inputs:
    """The scenarios to run and what was done to get them.

    Attributes
    ----------
    sources : dict
        Scenario name -> the archive (fmu) or folder (inprocess) to run.
    notes : list of str
        What the report should say about them (e.g. sources generated for this run).
    tmp : TemporaryDirectory or None
        Private folder of generated scenarios, removed by :meth:`cleanup`.
    """

    sources: dict[str, Path]
    notes: list[str] = field(default_factory=list)
    tmp: tempfile.TemporaryDirectory[str] | None = None

    def cleanup(self) -> None:
        """Remove the private scenario folder, if any."""
        if self.tmp is not None:
            self.tmp.cleanup()
            self.tmp = None


def prepare_inputs(
    backend: str,
    names: Sequence[str] | None = None,
    regenerate: bool = False,
    log: Callable[[str], None] = log_stderr,
    scenario_dir: Path | None = None,
    fmu_dir: Path | None = None,
    archive_dir: Path | None = None,
) -> Inputs:
    """Check the sources, build the FMUs and pack the archives that are missing or stale.

    When the committed sources in ``scenario_dir`` differ from what
    ``components/parameters/`` generates (a recalibration not yet written out), the
    run uses scenarios generated from the code into a private folder, so the report's
    parameter table is what ran; ``regenerate`` rewrites the committed ones instead.

    Parameters
    ----------
    backend : {'fmu', 'inprocess'}
        'inprocess' runs the source folders and needs no FMU (nor a native name).
    names : sequence of str, optional
        Scenario names of :data:`KNOWN_NAMES` (default: the eight paper scenarios).
    regenerate : bool
        Rewrite stale source folders in ``scenario_dir``.
    log : callable
        Receives one line per action.
    scenario_dir, fmu_dir, archive_dir : Path, optional
        Scenario sources, FMU folder and archive folder (default: the workspace's).
    """
    names = list(names or SCENARIO_NAMES)
    native = [n for n in names if n in NATIVE_NAMES]
    if native and backend != "fmu":
        raise UserError(
            f"scenario {native[0]}: native FMUs have no in-process implementation; "
            "use --backend fmu"
        )
    scenario_dir = scenario_dir or SCENARIO_SOURCES
    fmu_dir = fmu_dir or workspace.fmu_dir()
    archive_dir = archive_dir or workspace.archive_dir()
    committed = [n for n in names if n not in native]
    stale = stale_sources(scenario_dir, committed) if committed else []
    inputs = Inputs({})
    run_dir = scenario_dir
    if stale and regenerate:
        generate_all_sources(scenario_dir)
        log(f"regenerated {len(stale)} scenario source folder(s) in {scenario_dir}")
    elif stale:
        inputs.tmp = tempfile.TemporaryDirectory(prefix="capsule-cosim-sources-")
        run_dir = archive_dir = Path(inputs.tmp.name)
        generate_all_sources(run_dir)
        note = (
            f"The committed sources of {len(stale)} scenario(s) in {scenario_dir.name}/ "
            f"({', '.join(stale)}) differ from components/parameters/; this run used "
            "the scenarios generated from the code (write them out with "
            "capsule-cosim build --regenerate-sources)."
        )
        inputs.notes.append(note)
        log(f"note: {note}")
    if backend == "inprocess":
        inputs.sources = {n: run_dir / n for n in names}
        return inputs
    try:
        if native:  # first: without a C compiler, stop before building anything
            build_native(fmu_dir, native[0], log)
        before = {n: _mtime(fmu_dir / f"{n}.fmu") for n in SCRIPTS}
        build_fmus(fmu_dir)
        rebuilt = [n for n in SCRIPTS if _mtime(fmu_dir / f"{n}.fmu") != before[n]]
        if rebuilt:
            log(f"built FMUs: {', '.join(rebuilt)}")
        with tempfile.TemporaryDirectory(prefix="capsule-cosim-native-") as tmp:
            folders = {n: run_dir / n for n in names}
            folders.update(write_native_sources(native, Path(tmp)))
            outdated = [
                n
                for n in names
                if not archive_is_current(folders[n], archive_dir / f"{n}.ssp", fmu_dir)
            ]
            for n in outdated:
                pack_checked(folders[n], archive_dir / f"{n}.ssp", fmu_dir)
        if outdated and inputs.tmp is None:
            log(f"packed {len(outdated)} scenario archive(s) into {archive_dir}")
    except BaseException:
        inputs.cleanup()
        raise
    inputs.sources = {n: archive_dir / f"{n}.ssp" for n in names}
    return inputs


def build_native(fmu_dir: Path, scenario: str, log: Callable[[str], None] = log_stderr) -> None:
    """Build the native FMUs into ``fmu_dir`` (those whose sources changed) for ``scenario``.

    Raises
    ------
    UserError
        One line when they cannot be built here (no C compiler, an unsupported
        platform) or the compiler fails.
    """
    before = {n: _mtime(fmu_dir / f"{n}.fmu") for n in NATIVE_MODELS}
    done = build_native_fmus(fmu_dir)
    if done.skipped is not None:
        reason = done.skipped.split(": ", 1)[-1]
        raise UserError(f"scenario {scenario}: its native FMUs cannot be built here: {reason}")
    rebuilt = [n for n in NATIVE_MODELS if _mtime(fmu_dir / f"{n}.fmu") != before[n]]
    if rebuilt:
        log(f"built native FMUs: {', '.join(rebuilt)}")


def _mtime(p: Path) -> float | None:
    """Modification time of ``p``, s, or None if it does not exist."""
    try:
        return p.stat().st_mtime_ns / 1e9
    except OSError:
        return None


def pack_checked(source: Path, archive: Path, fmu_dir: Path) -> Path:
    """Pack ``source`` into ``archive`` with the FMUs of ``fmu_dir``, then load it once.

    The archive is packed beside ``archive`` under a temporary name and takes its name
    only once it loads: a refused archive leaves nothing behind, and an archive already
    there stays as it was.
    """
    archive.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{archive.stem}-", suffix=".ssp", dir=archive.parent)
    os.close(fd)
    packed = Path(name)
    try:
        pack(source, packed, fmu_dir)
        try:
            load_scenario(packed, backend="fmu").cleanup()
        except UserError as exc:  # named as the archive it was to be
            text = str(exc).replace(str(packed), str(archive))
            raise UserError(f"{text} ({archive.name} not written)") from None
        os.replace(packed, archive)
    finally:
        packed.unlink(missing_ok=True)
    return archive


def write_native_sources(names: Sequence[str], dest: Path) -> dict[str, Path]:
    """Write the sources of native-physics scenarios into ``dest/<name>/``; name -> folder.

    They are derived from the paper scenarios (:mod:`.native`) and never committed: the
    folders serve the archive check and the packing only.
    """
    folders = {n: Path(dest) / n for n in names}
    for n, folder in folders.items():
        write_sources(native_scenario(n), folder)
    return folders


def pack_native(fmu_dir: Path, archive_dir: Path) -> list[Path]:
    """Pack ``archive_dir/<name>.ssp`` for every name of :data:`NATIVE_NAMES` and check it.

    ``fmu_dir`` must hold the Python and the native FMUs.
    """
    with tempfile.TemporaryDirectory(prefix="capsule-cosim-native-") as tmp:
        folders = write_native_sources(NATIVE_NAMES, Path(tmp))
        return [pack_checked(f, archive_dir / f"{n}.ssp", fmu_dir) for n, f in folders.items()]


def pack_all(scenario_dir: Path, fmu_dir: Path, archive_dir: Path) -> list[Path]:
    """Pack every ``scenario_dir/<name>/`` into ``archive_dir/<name>.ssp`` and check it."""
    return [
        pack_checked(src, archive_dir / f"{src.name}.ssp", fmu_dir)
        for src in sorted(p.parent for p in scenario_dir.glob(f"*/{SSD_NAME}"))
    ]


def resolve(scenario: str, backend: str, log: Callable[[str], None] = log_stderr) -> Path:
    """The archive (FMU backend) or source folder (in-process) that SCENARIO names.

    Parameters
    ----------
    scenario : str
        A ``.ssp`` path, a scenario folder, or a scenario name of :data:`KNOWN_NAMES`.
        A name is the name wherever the command runs, even beside a file or folder
        spelt the same (an earlier run's ``--out NAME``); ``./NAME`` is that path.
    backend : {'fmu', 'inprocess'}
        The slave backend the scenario will run on.
    log : callable
        Receives one line per build action.

    Returns
    -------
    Path
        For a name whose sources were generated into a private folder (the committed
        ones being stale), a copy of the archive in a fresh temporary folder, removed
        when the process exits.
    """
    if scenario not in KNOWN_NAMES:
        p = Path(scenario)
        if p.exists():
            return p
        if "/" in scenario or scenario.endswith(".ssp"):
            raise UserError(f"file {scenario}: no such scenario archive or folder")
        raise UserError(f"unknown scenario {scenario!r}; known: {', '.join(KNOWN_NAMES)}")
    inputs = prepare_inputs(backend, [scenario], log=log)
    source = inputs.sources[scenario]
    if inputs.tmp is None:
        return source
    folder = process_folder("capsule-cosim-scenario-")
    kept = folder / source.name
    if source.is_dir():
        shutil.copytree(source, kept)
    else:
        kept.write_bytes(source.read_bytes())
    inputs.cleanup()
    return kept

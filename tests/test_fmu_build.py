"""FMU build: determinism, incremental rebuild, validity of the model descriptions."""

from __future__ import annotations

import shutil
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree

import pytest
import pythonfmu
from fmpy import read_model_description
from fmpy.validation import validate_fmu
from test_fmu_support import built_fmus, temp_copy_of_sources

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.build import (
    SCRIPTS,
    build_fmus,
    builtin_source,
    source_hashes,
    stored_hash,
)
from capsule_cosim.harness.fmu.native import compiler
from capsule_cosim.harness.fmu.python_loader import (
    PYTHONFMU_LOADER,
    VARIABLE_TABLE,
    loader_binary,
)


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return built_fmus(tmp_path_factory.getbasetemp())


def test_every_component_has_a_unique_script() -> None:
    assert set(SCRIPTS) == set(COMPONENTS)
    assert len(set(SCRIPTS.values())) == len(SCRIPTS)
    here = Path(__file__).resolve().parents[1] / "fmus"
    for stem in SCRIPTS.values():
        assert (here / f"{stem}.py").is_file()


@pytest.mark.slow  # builds every FMU again: over 10 s
def test_build_all_deterministic_incremental(tmp_path: Path) -> None:
    first = build_fmus(tmp_path / "a")
    second = build_fmus(tmp_path / "b", force=True)
    for name in first:
        assert first[name].read_bytes() == second[name].read_bytes(), name
    # Up to date: nothing rewritten.
    stamps = {n: p.stat().st_mtime_ns for n, p in first.items()}
    time.sleep(0.01)
    build_fmus(tmp_path / "a")
    assert {n: p.stat().st_mtime_ns for n, p in first.items()} == stamps


def test_two_writers_of_one_archive_never_share_a_file(tmp_path: Path) -> None:
    # Two runs building one cache at once each write every FMU; with one temporary name
    # they wrote into one file and renamed it from under each other.
    import os
    from concurrent.futures import ProcessPoolExecutor

    from capsule_cosim.harness.fmu.build import _write_zip

    path = tmp_path / "Model.fmu"
    entries = {f"resources/{k}.bin": os.urandom(1 << 20) for k in range(4)}
    with ProcessPoolExecutor(2) as pool:
        jobs = [pool.submit(_write_zip, path, entries) for _ in range(16)]
        for job in jobs:
            job.result()  # raises what the writer raised
    with zipfile.ZipFile(path) as zf:
        assert zf.testzip() is None
        assert {n: zf.read(n) for n in zf.namelist()} == entries
    assert [p.name for p in tmp_path.iterdir()] == ["Model.fmu"]
    assert (path.stat().st_mode & 0o777) == 0o644


@pytest.mark.slow  # builds every FMU again: over 10 s
def test_only_changed_fmu_is_rebuilt(tmp_path: Path) -> None:
    src = temp_copy_of_sources()
    try:
        before = build_fmus(tmp_path, source_root=src)
        hashes = {n: stored_hash(p) for n, p in before.items()}
        script = src / "fmus" / "capsule_imu_fmu.py"
        script.write_text(script.read_text() + "\n# changed\n")
        after = build_fmus(tmp_path, source_root=src)
        hashes_after = {n: stored_hash(p) for n, p in after.items()}
        changed = {n for n in after if hashes_after[n] != hashes[n]}
        assert changed == {"Imu"}
        (src / "components" / "base.py").write_text(
            (src / "components" / "base.py").read_text() + "\n# changed\n"
        )
        again = build_fmus(tmp_path, source_root=src)
        assert all(stored_hash(p) != hashes_after[n] for n, p in again.items())
    finally:
        shutil.rmtree(src)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_validate_fmu_zero_problems(fmus: dict[str, Path], name: str) -> None:
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_model_description_is_complete(fmus: dict[str, Path], name: str) -> None:
    md = read_model_description(str(fmus[name]))
    assert md.author and md.version and md.license and md.description
    assert md.defaultExperiment is not None and md.defaultExperiment.stepSize
    units = {u.name: u for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        assert v.variability is not None, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
            if v.unit == "rad":
                assert v.displayUnit == "deg", v.name
    assert units.get("rad") is None or [d.name for d in units["rad"].displayUnits] == ["deg"]
    with zipfile.ZipFile(fmus[name]) as zf:
        root = ElementTree.fromstring(zf.read("modelDescription.xml"))
    sv = root.find("ModelVariables")
    assert sv is not None
    for var in sv:
        assert var.get("variability") is not None
        if var.get("causality") == "output":
            assert var.get("initial") == "calculated"
    structure = root.find("ModelStructure")
    assert structure is not None
    for unknown in structure.iter("Unknown"):
        assert unknown.get("dependencies") is not None
    outputs = structure.find("Outputs")
    assert outputs is not None and len(outputs) == sum(
        var.get("causality") == "output" for var in sv
    )
    assert all(u.get("dependencies") == "" for u in outputs)  # no direct feedthrough
    frame = [v for v in md.modelVariables if v.name == "frame"]
    assert all(v.type == "Integer" for v in frame)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_every_parameter_start_value_reads_back_as_the_components_default(
    fmus: dict[str, Path], name: str
) -> None:
    # A scenario that takes the defaults from the model description (a swapped slot)
    # runs as the component's own defaults, bit for bit.
    import dataclasses

    defaults = {f.name: f.default for f in dataclasses.fields(COMPONENTS[name].params)}
    md = read_model_description(str(fmus[name]))
    checked = 0
    for v in md.modelVariables:
        if v.causality == "parameter" and v.type == "Real" and v.name in defaults:
            assert float(v.start) == float(defaults[v.name]), v.name  # type: ignore[arg-type]
            checked += 1
    assert checked >= 1


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_capability_flags_match_implementation(fmus: dict[str, Path], name: str) -> None:
    cs = read_model_description(str(fmus[name])).coSimulation
    assert cs.canSerializeFMUstate is False
    assert cs.canGetAndSetFMUstate is (name not in ("MpcController", "LabviewLink"))
    assert cs.canBeInstantiatedOnlyOncePerProcess is False


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_the_binarys_variable_table_is_the_model_descriptions(
    fmus: dict[str, Path], name: str
) -> None:
    # read independently of the build: FMPy's reading of the model description
    with zipfile.ZipFile(fmus[name]) as zf:
        table = zf.read(f"resources/{VARIABLE_TABLE}").decode().splitlines()
    md = read_model_description(str(fmus[name]))
    cs = md.coSimulation
    assert cs is not None
    variables = sorted(md.modelVariables, key=lambda v: v.valueReference)
    assert [v.valueReference for v in variables] == list(range(len(variables)))
    assert table == [
        "capsule-cosim variables 1",
        f"guid {md.guid}",
        f"canGetAndSetFMUstate {int(cs.canGetAndSetFMUstate)}",
        f"canSerializeFMUstate {int(cs.canSerializeFMUstate)}",
        f"size {len(variables)}",
        *(f"{v.valueReference} {v.type} {v.causality} {v.name}" for v in variables),
    ]


def test_fmu_carries_its_sources(fmus: dict[str, Path]) -> None:
    with zipfile.ZipFile(fmus["CapsulePlant"]) as zf:
        names = zf.namelist()
        module = zf.read("resources/slavemodule.txt").decode()
    assert names == sorted(names)
    assert f"resources/{module}.py" in names
    assert module.startswith("capsule_plant_fmu_")
    assert "resources/capsule-cosim-bundle/components/registry.py" in names
    assert "resources/capsule-cosim-bundle/components/data/actuation_table.csv" in names
    assert not any(n.startswith("resources/components/") for n in names)
    assert all(zf.getinfo(n).date_time == (1980, 1, 1, 0, 0, 0) for n in names)


def _binaries(fmu: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(fmu) as zf:
        return {n: zf.read(n) for n in zf.namelist() if n.startswith("binaries/linux64/")}


PYTHONFMU_SO = next((Path(pythonfmu.__file__).parent / "resources" / "binaries").rglob("*.so"))


@pytest.mark.skipif(compiler() is None, reason="no C compiler (cc) for the FMU binary")
def test_binary_loads_libpython_then_pythonfmus_loader(fmus: dict[str, Path]) -> None:
    binaries = _binaries(fmus["Imu"])
    assert set(binaries) == {"binaries/linux64/Imu.so", f"binaries/linux64/{PYTHONFMU_LOADER}"}
    assert binaries[f"binaries/linux64/{PYTHONFMU_LOADER}"] == PYTHONFMU_SO.read_bytes()
    assert binaries["binaries/linux64/Imu.so"] == loader_binary()


def test_without_a_compiler_pythonfmus_loader_is_the_binary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CC", "no-such-cc-for-this-test")
    fmu = build_fmus(tmp_path, names=["Imu"])["Imu"]
    assert _binaries(fmu) == {"binaries/linux64/Imu.so": PYTHONFMU_SO.read_bytes()}
    assert validate_fmu(str(fmu)) == []


@pytest.mark.skipif(compiler() is None, reason="no C compiler (cc) for the FMU binary")
def test_a_compiler_installed_later_rebuilds_the_fmu(monkeypatch: pytest.MonkeyPatch) -> None:
    with_cc = source_hashes(builtin_source("Imu"))["fmu"]
    monkeypatch.setenv("CC", "no-such-cc-for-this-test")
    assert source_hashes(builtin_source("Imu"))["fmu"] != with_cc


def test_a_compiler_that_fails_on_the_binary_leaves_a_usable_fmu(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CC", "false")  # found, and fails on every input
    fmu = build_fmus(tmp_path, names=["Imu"])["Imu"]
    warning = [ln for ln in capfd.readouterr().err.splitlines() if "warning" in ln]
    assert len(warning) == 1
    assert "python_loader.c: " in warning[0] and "a C host must preload libpython" in warning[0]
    assert _binaries(fmu) == {"binaries/linux64/Imu.so": PYTHONFMU_SO.read_bytes()}
    assert validate_fmu(str(fmu)) == []
    # stale by construction: the next build tries the binary again
    assert stored_hash(fmu) != source_hashes(builtin_source("Imu"))["fmu"]

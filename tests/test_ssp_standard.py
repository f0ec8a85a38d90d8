"""What SSP 1.0 allows and this reader does not apply is refused in one line naming the
file and the element (never dropped in silence); what it allows and the reader
applies (a percent-encoded component ``source``) works."""

from __future__ import annotations

import zipfile
from fractions import Fraction
from pathlib import Path

from bad_input_cases import (
    NAME,
    SSD_FILE,
    Case,
    Inputs,
    refusal_test,
    run_args,
    run_fmu,
    ssd,
    ssp,
)

from capsule_cosim.harness.ssp import SSD_NAME, load_scenario, read_ssp, write_sources
from capsule_cosim.harness.ssp.model import ComponentSpec, Scenario

SYSTEM_SSV = b"""<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
    version="1.0" name="system">
  <ssv:Parameters>
    <ssv:Parameter name="controller.rate_hz"><ssv:Real value="-5"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>"""
SYSTEM_BINDING = (
    "<ssd:ParameterBindings>"
    '<ssd:ParameterBinding source="resources/system.ssv"/>'
    "</ssd:ParameterBindings>\n    <ssd:Elements>"
)
IMU_BINDING = '<ssd:ParameterBinding source="resources/imu.ssv"/>'
INLINE = (
    '<ssd:ParameterValues><ssv:ParameterSet version="1.0" name="imu"><ssv:Parameters>'
    '<ssv:Parameter name="seed"><ssv:Integer value="3"/></ssv:Parameter>'
    "</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>"
)


def _archive_ssd(old: str, new: str, extra: dict[str, bytes] | None = None):
    """A copy of the good archive with its SSD edited (and members added)."""

    def make(i: Inputs) -> Path:
        text = (i.sources / SSD_NAME).read_text()
        assert old in text
        return ssp({SSD_NAME: text.replace(old, new, 1).encode()}, extra=extra)(i)

    return make


ARCHIVE_SSD = f"{NAME}.ssp/{SSD_NAME}"

CASES = [
    # FMPy reads these values and the loader never saw them: rate_hz = -5 ran unchecked.
    Case(
        "system-parameter-bindings",
        _archive_ssd("<ssd:Elements>", SYSTEM_BINDING, {"resources/system.ssv": SYSTEM_SSV}),
        run_fmu(),
        2,
        (ARCHIVE_SSD, f"system {NAME}", "ParameterBindings on the system are not supported"),
    ),
    Case(
        "system-parameter-bindings-folder",
        ssd("<ssd:Elements>", SYSTEM_BINDING),
        run_args(),
        2,
        (SSD_FILE, f"system {NAME}", "ParameterBindings on the system are not supported"),
    ),
    # FMPy failed with "'NoneType' object has no attribute 'attrib'".
    Case(
        "signal-dictionary",
        ssd(
            "</ssd:Connections>",
            '</ssd:Connections>\n    <ssd:SignalDictionaries><ssd:SignalDictionary name="d">'
            '<ssd:DictionaryEntry name="x"><ssc:Real/></ssd:DictionaryEntry>'
            "</ssd:SignalDictionary></ssd:SignalDictionaries>",
        ),
        run_args(),
        2,
        (SSD_FILE, f"system {NAME}", "SignalDictionaries is not supported"),
    ),
    # Was ignored; a connection from it said "no component 'sdr'".
    Case(
        "signal-dictionary-reference",
        ssd(
            "</ssd:Elements>",
            '<ssd:SignalDictionaryReference name="sdr" dictionary="d"/>\n    </ssd:Elements>',
        ),
        run_args(),
        2,
        (SSD_FILE, f"system {NAME}", "SignalDictionaryReference is not supported"),
    ),
    Case(
        "implementation-model-exchange",
        ssd(
            'source="resources/Imu.fmu"',
            'source="resources/Imu.fmu" implementation="ModelExchange"',
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "implementation ModelExchange is not supported"),
    ),
    Case(
        "binding-inline-values-beside-source",
        ssd(
            IMU_BINDING,
            f'<ssd:ParameterBinding source="resources/imu.ssv">{INLINE}</ssd:ParameterBinding>',
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "resources/imu.ssv", "inline ParameterValues"),
    ),
    Case(
        "binding-source-base-component",
        ssd(
            IMU_BINDING, '<ssd:ParameterBinding source="resources/imu.ssv" sourceBase="component"/>'
        ),
        run_args(),
        2,
        (SSD_FILE, "component imu", "sourceBase 'component' is not supported"),
    ),
    Case(
        "binding-other-type",
        ssd(IMU_BINDING, '<ssd:ParameterBinding source="resources/imu.ssv" type="text/csv"/>'),
        run_args(),
        2,
        (SSD_FILE, "component imu", "type text/csv is not supported"),
    ),
    # FMPy looks "./resources/imu.ssv" up as a member name: the archive said "missing".
    Case(
        "binding-source-dot-slash",
        _archive_ssd(IMU_BINDING, '<ssd:ParameterBinding source="./resources/imu.ssv"/>'),
        run_fmu(),
        2,
        (ARCHIVE_SSD, "component imu", "'./resources/imu.ssv' is not supported"),
    ),
    Case(
        "binding-source-file-uri",
        ssd(IMU_BINDING, '<ssd:ParameterBinding source="file:///tmp/imu.ssv"/>'),
        run_args(),
        2,
        (SSD_FILE, "component imu", "'file:///tmp/imu.ssv' is not supported"),
    ),
]

test_unsupported_ssp_is_one_line_naming_the_element = refusal_test(CASES)


def test_percent_encoded_fmu_source_is_the_member_it_names(
    bad_input_base: tuple[Path, Path], tmp_path: Path
) -> None:
    """``source="resources/My%20Imu.fmu"`` (a URI, as libcosim reads it) is the archive
    member ``resources/My Imu.fmu``."""
    sources, archive = bad_input_base
    text = (sources / SSD_NAME).read_text()
    edited = tmp_path / "encoded.ssp"
    with zipfile.ZipFile(archive) as src, zipfile.ZipFile(edited, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            name = info.filename
            if name == SSD_NAME:
                data = text.replace('"resources/Imu.fmu"', '"resources/My%20Imu.fmu"').encode()
            elif name == "resources/Imu.fmu":
                name = "resources/My Imu.fmu"
            dst.writestr(name, data)
    loaded = load_scenario(edited, "fmu")
    try:
        imu = next(c for c in loaded.scenario.components if c.name == "imu")
        assert imu.source == "resources/My Imu.fmu"
        assert loaded.fmus["imu"].name == "My Imu.fmu"
    finally:
        loaded.cleanup()


def test_writer_encodes_the_source_the_reader_decodes(tmp_path: Path) -> None:
    """A source with a space is written as a URI and read back as the member's name; a
    component without connectors in a system without connections is written valid
    (SSP 1.0 has no empty ``Connectors`` or ``Connections``)."""
    member = "resources/My Imu.fmu"
    imu = ComponentSpec("imu", member, Fraction(1, 50), ())
    write_sources(Scenario("one", "", (imu,), (), Fraction(1, 1000)), tmp_path / "one")
    assert 'source="resources/My%20Imu.fmu"' in (tmp_path / "one" / SSD_NAME).read_text()
    assert read_ssp(tmp_path / "one").components[0].source == member

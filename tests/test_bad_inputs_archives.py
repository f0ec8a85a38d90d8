"""Bad archives, FMUs and table files a new user meets: each is refused with one line
naming the culprit (``bad_input_cases.check_refused``), before any FMU steps."""

from __future__ import annotations

from pathlib import Path

from bad_input_cases import (
    BINARY,
    DEG10_50,
    FMU_MEMBER,
    NAME,
    RAD,
    Case,
    Inputs,
    _param,
    archive_ssv,
    declare_max,
    in_fmu,
    limit,
    lut,
    lut_file,
    md_edit,
    not_a_zip,
    refusal_test,
    run_fmu,
    ssp,
    zeros,
)
from test_lut_maxwell import MAP

from capsule_cosim.harness.ssp import SSD_NAME, archive, reader

SSM = b"""<?xml version="1.0" encoding="UTF-8"?>
<ssm:ParameterMapping xmlns:ssm="http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
    xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" version="1.0">
  <ssm:MappingEntry source="theta0" target="theta0">
    <ssc:LinearTransformation factor="0.0" offset="1.2"/>
  </ssm:MappingEntry>
</ssm:ParameterMapping>
"""
"""A mapping that moves the plant's theta0 to 1.2 rad."""


def archive_mapping(i: Inputs) -> Path:
    """The good archive with a ParameterMapping (and its .ssm) on the plant's binding."""
    binding = '<ssd:ParameterBinding source="resources/plant.ssv"/>'
    text = (i.sources / SSD_NAME).read_text()
    assert binding in text
    mapped = binding[:-2] + '><ssd:ParameterMapping source="resources/plant.ssm"/>'
    edited = text.replace(binding, mapped + "</ssd:ParameterBinding>", 1)
    return ssp({SSD_NAME: edited.encode()}, extra={"resources/plant.ssm": SSM})(i)


ARCHIVE_CASES = [
    Case(
        "archive-parameter-mapping",
        archive_mapping,
        run_fmu(),
        2,
        (SSD_NAME, "component plant", "ParameterMapping is not supported"),
    ),
    Case("archive-not-a-zip", not_a_zip, run_fmu(), 2, (f"{NAME}.ssp", "not a readable")),
    Case(
        "archive-zip-bomb",
        ssp(extra={"resources/bomb.bin": zeros(64 * 2**20)}),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "resources/bomb.bin", "zip bomb"),
    ),
    Case(
        "archive-member-over-limit",
        limit(archive, "MAX_MEMBER_BYTES", 100_000),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "member 'resources/", "over the limit"),
    ),
    Case(
        "archive-total-over-limit",
        limit(archive, "MAX_TOTAL_BYTES", 1_000_000),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "add up", "over the limit"),
    ),
    Case(
        "archive-ssd-over-limit",
        limit(reader, "MAX_XML_BYTES", 1000),
        run_fmu(),
        2,
        (SSD_NAME, "larger than the 1000 bytes"),
    ),
    Case(
        "archive-zip-slip",
        ssp(extra={"../evil.txt": b"x"}),
        run_fmu(),
        2,
        ("'../evil.txt'", "zip-slip"),
    ),
    Case(
        "archive-fmu-missing",
        ssp(member_edits={FMU_MEMBER: None}),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "missing"),
    ),
    Case(
        "fmu-not-a-zip",
        ssp(fmu=FMU_MEMBER, fmu_edits=lambda d: b"garbage"),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "unreadable"),
    ),
    Case(
        "fmu-no-binary-for-platform",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: None})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "no binary for this platform", BINARY, "win64"),
    ),
    Case(
        "fmu-garbage-binary",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: b"this is no shared library"})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, BINARY, "not a shared library"),
    ),
    Case(
        "fmu-truncated-binary",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({BINARY: b"\x7fELF" + zeros(60)})),
        run_fmu(),
        2,
        (f"{NAME}.ssp", "component plant", "set-up", "CapsulePlant.fmu cannot be loaded"),
    ),
    Case(
        "fmu-zip-bomb",
        ssp(fmu=FMU_MEMBER, fmu_edits=in_fmu({}, {"resources/bomb.bin": zeros(64 * 2**20)})),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER, "resources/bomb.bin", "zip bomb"),
    ),
    Case(
        "fmu-no-cosimulation",
        ssp(fmu=FMU_MEMBER, fmu_edits=md_edit(b"<CoSimulation", b"<ModelExchange")),
        run_fmu(),
        2,
        ("component plant", FMU_MEMBER),
    ),
    Case(
        "fmu-ssv-above-declared-max",
        archive_ssv(
            "plant",
            _param("theta0", "0.0"),
            _param("theta0", "1.0"),
            fmu=FMU_MEMBER,
            fmu_edits=declare_max("theta0", "0.5"),
        ),
        run_fmu(),
        2,
        (
            "plant.ssv",
            "parameter theta0",
            "value 1.0",
            "maximum <= 0.5",
            "modelDescription.xml",
            FMU_MEMBER,
        ),
    ),
    # lut import
    Case(
        "lut-partial-range",
        lut_file(DEG10_50),
        lut(),
        2,
        ("maxwell.csv", "theta [deg]", "covers 10 to 50 deg", "0 to 90 deg"),
    ),
    Case(
        "lut-radians-under-deg",
        lut_file(RAD),
        lut(),
        2,
        ("maxwell.csv", "theta [deg]", "look like radians", "1.571"),
    ),
    Case(
        "lut-semicolons-with-bom",
        lut_file(sep=";", bom=True),
        lut(),
        2,
        ("maxwell.csv:1", "semicolons"),
    ),
    Case("lut-tabs", lut_file(sep="\t"), lut(), 2, ("maxwell.csv:1", "tabs")),
    Case("lut-missing-file", lambda i: i.tmp / "none.csv", lut(), 2, ("none.csv", "cannot read")),
    Case(
        "lut-unwritable-out",
        lut_file(),
        lambda p, i: ["lut", "import", str(p), "--map", MAP, "--out", "/proc/capsule-table.csv"],
        2,
        ("/proc/capsule-table.csv", "cannot write"),
    ),
]


test_bad_archive_is_one_line_naming_the_culprit = refusal_test(ARCHIVE_CASES)

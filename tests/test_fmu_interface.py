"""docs/interface.md is generated from the registry and must not go stale."""

from __future__ import annotations

from pathlib import Path

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.interface_doc import interface_markdown

DOC = Path(__file__).resolve().parents[1] / "docs" / "interface.md"


def test_interface_doc_is_up_to_date() -> None:
    assert DOC.read_text(encoding="utf-8") == interface_markdown(), (
        "docs/interface.md is stale: run `capsule-cosim build --doc --no-ssp`"
    )


def test_interface_doc_lists_the_contract() -> None:
    text = interface_markdown()
    for needle in ("| theta | output |", "| frame | output | discrete | Integer |", "| N_p |"):
        assert needle in text


def test_interface_doc_preamble_names_the_tunable_parameters() -> None:
    # The tables list tunable parameters (the estimators' notch_hz): the preamble must
    # not say every parameter is fixed.
    preamble = interface_markdown().split("\n## ")[0]
    tunable = [
        f.name
        for ct in COMPONENTS.values()
        for f in ct.fmi_parameters()
        if ct.variability(f) == "tunable"
    ]
    assert tunable
    assert "`tunable`" in preamble

"""An output folder holding files of another kind is left untouched: ``reproduce`` and
``analyze`` write a README.md among their files, and ``--out .`` in a project must not
replace the project's own."""

from __future__ import annotations

from pathlib import Path

import pytest

from capsule_cosim.harness.analysis import outputs as analysis_outputs
from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.paper.document import TITLE
from capsule_cosim.harness.paper.report import render_markdown
from capsule_cosim.harness.workspace import check_earlier_output

FOREIGN = "# My project\n\nNot a report.\n"


def test_a_folder_with_a_foreign_readme_is_refused_naming_it(tmp_path: Path) -> None:
    (tmp_path / "README.md").write_text(FOREIGN)
    with pytest.raises(UserError) as info:
        check_earlier_output(tmp_path, ("index.html", "README.md"), "Report")
    assert str(info.value) == (
        f"--out {tmp_path}: holds README.md, which is not from an earlier output of this "
        "command (its README.md would start with '# Report'); choose an empty folder"
    )


def test_a_written_file_without_the_commands_readme_is_refused(tmp_path: Path) -> None:
    (tmp_path / "index.html").write_text("<html></html>")
    with pytest.raises(UserError, match=r"holds index\.html, which is not from an earlier"):
        check_earlier_output(tmp_path, ("index.html", "README.md"), "Report")


@pytest.mark.parametrize(
    "files",
    [{}, {"notes.txt": "mine"}, {"README.md": "# Report\n", "index.html": "<html></html>"}],
    ids=["empty", "unrelated", "earlier-output"],
)
def test_an_empty_unrelated_or_earlier_output_folder_is_taken(
    tmp_path: Path, files: dict[str, str]
) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    check_earlier_output(tmp_path, ("index.html", "README.md"), "Report")
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == files
    check_earlier_output(tmp_path / "missing", ("index.html", "README.md"), "Report")


def test_the_titles_checked_are_the_first_lines_the_commands_write() -> None:
    assert render_markdown(TITLE, []).splitlines()[0] == f"# {TITLE}"
    assert analysis_outputs.README.startswith("# Linear analysis of the capsule pitch loop\n")


@pytest.mark.parametrize(
    "argv",
    [
        ["reproduce", "--backend", "inprocess", "--stop-time", "2"],
        ["analyze", "--no-margins", "--step-deg", "45", "--mpc-rates", "10"],
    ],
    ids=["reproduce", "analyze"],
)
def test_out_dot_in_a_project_leaves_its_readme(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    project = tmp_path / "project"
    project.mkdir()
    (project / "README.md").write_text(FOREIGN)
    assert main([*argv, "--out", str(project)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert f"--out {project}: holds README.md, which is not from an earlier output" in line
    assert [p.name for p in project.iterdir()] == ["README.md"]
    assert (project / "README.md").read_text() == FOREIGN

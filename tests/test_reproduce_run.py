"""``capsule-cosim reproduce`` end to end with a short stop time, and its report in Chromium.

One CLI run (3 s, in-process backend, two workers) is shared by the module; a second
run (one process) checks that the same seeds give the same ``metrics.json``.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from capsule_cosim.harness.cli.main import main
from capsule_cosim.harness.master import Exchange
from capsule_cosim.harness.paper.claims import CLAIMS, MANEUVERS, STRATEGIES, evaluate_claims
from capsule_cosim.harness.paper.document import FIGURES, OUTPUT_FILES
from capsule_cosim.harness.paper.report import (
    Cell,
    Code,
    Paragraph,
    Table,
    render_html,
    render_markdown,
)
from capsule_cosim.harness.paper.reproduce import reproduce
from capsule_cosim.harness.run.session import record_run
from capsule_cosim.harness.scenarios.catalogue import paper_scenario
from capsule_cosim.harness.scenarios.resolve import archive_is_current, stale_sources
from capsule_cosim.harness.ssp import pack, write_sources
from capsule_cosim.harness.workspace import SCENARIO_SOURCES
from capsule_cosim.harness.workspace import SOURCE_ROOT as REPO

STOP = "3"
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
)


@pytest.fixture(scope="module")
def short_run(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``capsule-cosim reproduce --backend inprocess --stop-time 3 --jobs 2``."""
    out = tmp_path_factory.mktemp("reproduce_short") / "report"
    cmd = [
        sys.executable,
        "-m",
        "capsule_cosim.harness.cli.main",
        "reproduce",
        "--backend",
        "inprocess",
        "--stop-time",
        STOP,
        "--jobs",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    return out, proc


@pytest.mark.slow
def test_every_file_is_written(short_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """index.html, README.md, the JSON files and the PNGs; the terminal summary."""
    out, proc = short_run
    for name in (*OUTPUT_FILES, *FIGURES.values()):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for png in FIGURES.values():
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # terminal summary: the table and one line per claim; no progress bar without a TTY
    assert "settling (sim)" in proc.stdout
    for c in CLAIMS:
        assert c.id in proc.stdout
    assert "\r[" not in proc.stderr


@pytest.mark.slow
def test_metrics_json_shape(short_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """One object per scenario with the run metrics, no wall-clock figures."""
    metrics = json.loads((short_run[0] / "metrics.json").read_text())
    assert isinstance(metrics, list) and len(metrics) == 8
    assert [(m["strategy"], m["maneuver"]) for m in metrics] == [
        (s, m) for s in STRATEGIES for m in MANEUVERS
    ]
    for m in metrics:
        assert m["scenario"] == f"{m['strategy']}_{m['maneuver']}"
        for key in (
            "settling_time_s",
            "settled",
            "overshoot_deg",
            "iae_deg_s",
            "peak_current_a",
            "estimate_rms_deg",
            "final_theta_deg",
            "control_start_s",
            "stop_time_s",
            "completed",
        ):
            assert key in m, key
        assert m["completed"] is True and m["backend"] == "inprocess"
        assert m["stop_time_s"] == pytest.approx(3.0)
        assert "wall_time_s" not in m  # wall clock lives in timing.json
    timing = json.loads((short_run[0] / "timing.json").read_text())
    assert set(timing["scenarios"]) == {m["scenario"] for m in metrics}


@pytest.mark.slow
def test_claims_json_shape(short_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """One object per claim, the verdict recomputable from metrics.json."""
    out = short_run[0]
    claims = json.loads((out / "claims.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert [c["id"] for c in claims] == [c.id for c in CLAIMS]
    for c in claims:
        assert c["status"] in ("pass", "fail", "inconclusive")
        assert c["passed"] is (c["status"] == "pass")
        assert c["claim"] and c["source"] and c["criterion"] and c["figure"]
        assert set(c["simulated"]) <= set(MANEUVERS)
    assert claims == evaluate_claims(metrics)
    # 3 s cannot show "does not settle within 20 s"
    by_id = {c["id"]: c for c in claims}
    assert by_id["onoff_over_20s"]["status"] == "inconclusive"


def _reproduce_in_process(out: Path, exchange: Exchange = "gauss-seidel") -> Path:
    """The short reproduction in this process (one job, no progress bar); ``out``."""
    reproduce(
        out,
        backend="inprocess",
        jobs=1,
        stop_time=Fraction(STOP),
        show_progress=False,
        log=lambda _: None,
        exchange=exchange,
    )
    return out


@pytest.mark.slow
def test_same_seeds_same_metrics(
    short_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    """A second run, in one process instead of two workers, writes identical files."""
    out = _reproduce_in_process(tmp_path / "again")
    for name in ("metrics.json", "claims.json"):
        assert (out / name).read_bytes() == (short_run[0] / name).read_bytes(), name


@pytest.mark.slow
def test_jacobi_exchange_reproduces_in_that_order(
    short_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    """``--exchange jacobi``: every scenario as ``run --exchange jacobi`` runs it."""
    out = _reproduce_in_process(tmp_path / "jacobi", "jacobi")
    jacobi = {m["scenario"]: m for m in json.loads((out / "metrics.json").read_text())}
    gauss = {m["scenario"]: m for m in json.loads((short_run[0] / "metrics.json").read_text())}
    assert {m["exchange"] for m in jacobi.values()} == {"jacobi"}
    assert {m["exchange"] for m in gauss.values()} == {"gauss-seidel"}
    name = "mpc_cam30_0to30"
    alone = record_run(
        SCENARIO_SOURCES / name,
        "inprocess",
        tmp_path / "one",
        Fraction(STOP),
        False,
        exchange="jacobi",
    )
    assert jacobi[name]["iae_deg_s"] == alone.metrics["iae_deg_s"]
    assert jacobi[name]["iae_deg_s"] != gauss[name]["iae_deg_s"]  # one step of lag per link
    assert "--exchange jacobi" in (out / "README.md").read_text()
    assert json.loads((out / "timing.json").read_text())["exchange"] == "jacobi"


@pytest.mark.slow
def test_report_content(short_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    """Figures referenced relatively, the tables, the same content in both files."""
    out = short_run[0]
    html = (out / "index.html").read_text(encoding="utf-8")
    md = (out / "README.md").read_text(encoding="utf-8")
    assert html.startswith("<!DOCTYPE html>")
    for png in FIGURES.values():
        assert f'src="{png}"' in html and f"]({png})" in md
    assert 'id="results-table"' in html and 'id="claims-table"' in html
    assert "components/data/actuation_table.csv" in html  # parameter sources listed
    # the same content: every table row of the HTML is in the Markdown
    assert html.count("<tr>") == sum(1 for line in md.splitlines() if line.startswith("| "))
    for c in json.loads((out / "claims.json").read_text()):
        assert c["claim"].split(" (")[0][:40] in md


def _chromium() -> str:
    """The Chromium executable, or skip."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (Debian package `chromium`; .ci/run installs it)")
    return exe


PROBE = """
<img src="probe-missing-image.png" alt="probe: must be reported broken">
<script>
window.addEventListener("load", function () {
  var out = Array.from(document.images).map(function (img) {
    return img.getAttribute("src") + "=" + (img.complete && img.naturalWidth > 0 ? "ok" : "broken");
  });
  var rows = document.querySelectorAll("#results-table tbody tr").length;
  var pre = document.createElement("pre");
  pre.id = "probe-result";
  pre.textContent = "IMAGES " + out.join(" ") + " ROWS " + rows;
  document.body.appendChild(pre);
});
</script>
"""


@pytest.mark.slow
def test_index_html_in_headless_chromium(
    short_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    """Every image of index.html loads in Chromium and the table is there; a screenshot renders."""
    exe = _chromium()
    out = short_run[0]
    html = (out / "index.html").read_text(encoding="utf-8")
    assert html.count("</body>") == 1
    # the page plus a probe script (and one missing image, to show the probe detects it)
    probe = out / "_probe.html"
    probe.write_text(html.replace("</body>", PROBE + "</body>"), encoding="utf-8")

    def run(*args: str, profile: str) -> subprocess.CompletedProcess[str]:
        """Run Chromium with the common flags and a fresh profile."""
        cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / profile}", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120)

    dom = run(
        "--run-all-compositor-stages-before-draw",
        "--virtual-time-budget=15000",
        "--dump-dom",
        probe.as_uri(),
        profile="dom",
    )
    found = re.search(r'<pre id="probe-result">(.*?)</pre>', dom.stdout, re.S)
    assert found, f"probe did not run; chromium stderr: {dom.stderr[-2000:]}"
    text = found.group(1)
    images = dict(item.split("=") for item in text.split(" ROWS ")[0].split()[1:])
    assert images.pop("probe-missing-image.png") == "broken"
    assert images == dict.fromkeys(FIGURES.values(), "ok")
    assert int(text.split(" ROWS ")[1]) == 8

    shot = tmp_path / "reproduce_index.png"
    res = run(
        "--hide-scrollbars",
        "--window-size=1280,2400",
        "--virtual-time-budget=15000",
        f"--screenshot={shot}",
        (out / "index.html").as_uri(),
        profile="shot",
    )
    assert shot.is_file() and shot.stat().st_size > 10_000, res.stderr[-2000:]


def _cli(*argv: str) -> tuple[int, str]:
    """Run ``capsule-cosim reproduce ARGV`` in-process: (exit status, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["reproduce", *argv])
    return code, err.getvalue()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("--jobs", "0"), "--jobs 0: must be at least 1"),
        (("--stop-time", "abc"), "--stop-time abc"),
        (("--stop-time", "-1"), "--stop-time -1"),
    ],
)
def test_bad_options_are_one_line_errors(
    argv: tuple[str, ...], message: str, tmp_path: Path
) -> None:
    """Bad options end with a one-line error and status 2."""
    code, err = _cli(*argv, "--backend", "inprocess", "--out", str(tmp_path / "r"))
    assert code == 2
    assert (
        err.count("\n") == 1
        and message in err
        and err.startswith("capsule-cosim reproduce: error:")
    )


def test_out_is_a_file(tmp_path: Path) -> None:
    """An --out that is a file is a user error."""
    f = tmp_path / "file"
    f.write_text("x")
    code, err = _cli("--backend", "inprocess", "--out", str(f))
    assert code == 2 and f"--out {f}: is a file, not a folder" in err


def _copy_scenario(tmp_path: Path, name: str = "onoff_0to30") -> tuple[Path, Path]:
    """A scenario source folder and fake FMUs under ``tmp_path``."""
    scen = tmp_path / "ssp_scenarios"
    shutil.copytree(SCENARIO_SOURCES / name, scen / name)
    fmus = tmp_path / "fmus"
    fmus.mkdir()
    for model in re.findall(
        r'source="resources/(\w+)\.fmu"', (scen / name / "SystemStructure.ssd").read_text()
    ):
        (fmus / f"{model}.fmu").write_bytes(f"fake {model}".encode())
    return scen, fmus


def test_archive_staleness(tmp_path: Path) -> None:
    """An archive is stale when missing, or an FMU or a source changed."""
    scen, fmus = _copy_scenario(tmp_path)
    src, archive = scen / "onoff_0to30", scen / "onoff_0to30.ssp"
    assert not archive_is_current(src, archive, fmus)  # missing
    pack(src, archive, fmus)
    assert archive_is_current(src, archive, fmus)
    (fmus / "Imu.fmu").write_bytes(b"rebuilt")
    assert not archive_is_current(src, archive, fmus)  # an FMU changed
    pack(src, archive, fmus)
    ssv = src / "resources" / "imu.ssv"
    ssv.write_text(ssv.read_text() + "\n")
    assert not archive_is_current(src, archive, fmus)  # a source changed


def test_stale_sources_are_detected(tmp_path: Path) -> None:
    """Sources differing from what the code generates are reported."""
    scen = tmp_path / "ssp_scenarios"
    write_sources(paper_scenario("onoff_0to30"), scen / "onoff_0to30")
    assert stale_sources(scen, ["onoff_0to30"]) == []
    assert stale_sources(scen, ["onoff_90to30"]) == ["onoff_90to30"]  # missing folder
    ssv = scen / "onoff_0to30" / "resources" / "camera.ssv"
    ssv.write_text(ssv.read_text() + "\n")
    assert stale_sources(scen, ["onoff_0to30"]) == ["onoff_0to30"]


def test_markdown_and_html_escape_data() -> None:
    """Data with markup characters is escaped in both formats."""
    blocks: list[Any] = [
        Paragraph(("<script>alert(1)</script> & a|b *x* mpc_cam30 ", Code("a|b"))),
        Table(("h<1>",), ((Cell(("x|y <b>",), "fail"),),), "cap & <i>", "t"),
    ]
    html = render_html("T <&>", blocks)
    assert "<script>" not in html and "&lt;script&gt;" in html and "&amp;" in html
    assert "<title>T &lt;&amp;&gt;</title>" in html
    md = render_markdown("T", blocks)
    assert "a\\|b \\*x\\* mpc_cam30" in md and "\\<script>" in md
    assert "| x\\|y \\<b> |" in md


@pytest.mark.slow
def test_progress_bar_across_worker_processes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With a bar, the workers report their simulated time through the pool's queue."""
    reproduce(
        tmp_path / "r",
        backend="inprocess",
        jobs=2,
        stop_time=Fraction(3, 2),  # the shortest stop the claims accept: after control start
        show_progress=True,
        log=lambda _: None,
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1  # one bar, redrawn in place
    assert "100%" in err and "12.0/12.0 s simulated" in err
    assert " 0%" in err

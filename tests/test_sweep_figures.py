"""Sweep figures: aggregation over seeds, the stability-map comparison, the files written."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from capsule_cosim.harness.master import UserError
from capsule_cosim.harness.sweep import load_spec
from capsule_cosim.harness.sweep.figures import (
    aggregate,
    compare_stability,
    heatmap_axes,
    read_stability_map,
    write_figures,
)

SPEC = """
scenario = "mpc_ekf_cam1_0to30"
backend = "inprocess"
[[axes]]
parameter = "controller.rate_hz"
values = [8.0, 10.0]
[[axes]]
parameter = "camera.hold_rate_hz"
values = [5.0, 30.0]
[seeds]
values = [[1, 2], [3, 7], [4, 11]]
"""
SETTLED = {(8.0, 5.0): 0, (8.0, 30.0): 3, (10.0, 5.0): 2, (10.0, 30.0): 3}
"""(MPC rate, camera rate) -> seeds that settle (of 3)."""


def rows() -> list[dict[str, object]]:
    out = []
    for (fm, fc), n in SETTLED.items():
        for k in range(3):
            ts = 2.0 + k if k < n else None
            out.append(
                {
                    "cell": f"{fm}-{fc}-{k}",
                    "scenario": "mpc_ekf_cam1_0to30",
                    "seed": k,
                    "controller.rate_hz": fm,
                    "camera.hold_rate_hz": fc,
                    "imu.seed": k,
                    "camera.seed": k + 1,
                    "settling_time_s": ts,
                    "settled": ts is not None,
                    "status": "ok",
                    "error": None,
                }
            )
    out.append({**out[0], "cell": "lost", "status": "failed", "settled": None})
    return out


def stability_map(path: Path, unstable: set[tuple[float, float]]) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["mpc_rate_hz", "camera_rate_hz", "estimator", "spectral_radius", "stable"])
        for fm, fc in SETTLED:
            for est in ("ekf", "camera_only"):
                bad = (fm, fc) in unstable and est == "ekf"
                w.writerow([fm, fc, est, 1.01 if bad else 0.97, not bad])
    return path


def test_aggregate_counts_successful_runs_only() -> None:
    runs = [*rows()[:3], rows()[-1]]  # (8, 5 Hz): none settled, and a failed run
    frac, ts = aggregate(runs)
    assert frac == 0.0 and math.isnan(ts)
    frac, ts = aggregate(rows()[6:9])  # (10, 5 Hz): two of three settle, at 2 s and 3 s
    assert frac == pytest.approx(2 / 3) and ts == 2.5
    assert all(math.isnan(v) for v in aggregate([rows()[-1]]))


def test_mismatches_between_the_lifted_map_and_the_simulation(tmp_path: Path) -> None:
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    spec = load_spec(path)
    assert heatmap_axes(spec) == ("controller.rate_hz", "camera.hold_rate_hz")
    table = read_stability_map(stability_map(tmp_path / "map.csv", {(10.0, 30.0), (8.0, 30.0)}))
    panels = compare_stability(spec, rows(), table)
    assert list(panels) == ["all"]
    verdict = {(r["mpc_rate_hz"], r["camera_rate_hz"]): r["agree"] for r in panels["all"]}
    # lifted stable, none settled; unstable, all settled (twice); stable, most settled
    assert verdict == {
        (8.0, 5.0): False,
        (8.0, 30.0): False,
        (10.0, 5.0): True,
        (10.0, 30.0): False,
    }
    assert {r["estimator"] for r in panels["all"]} == {"ekf"}
    written = write_figures(spec, rows(), tmp_path, tmp_path / "map.csv")
    names = sorted(p.name for p in written)
    assert names == [
        "heatmap_settled_fraction.png",
        "heatmap_settling_time.png",
        "hist_seeds.png",
        "stability_compare.csv",
        "stability_compare.png",
    ]
    assert all(p.stat().st_size > 1000 for p in written if p.suffix == ".png")
    lines = (tmp_path / "stability_compare.csv").read_text().splitlines()
    assert len(lines) == 5 and lines[0].startswith('"panel","estimator","mpc_rate_hz"')


def test_a_map_without_its_columns_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "map.csv"
    bad.write_text("mpc_rate_hz,camera_rate_hz\n1,2\n")
    with pytest.raises(UserError, match=f"file {bad}: a stability map needs the columns"):
        read_stability_map(bad)


def test_a_monte_carlo_without_seeds_gets_histograms_over_its_samples(tmp_path: Path) -> None:
    path = tmp_path / "tol.toml"
    path.write_text(
        'scenarios = ["mpc_cam30_0to30", "mpc_ekf_cam1_0to30"]\nbackend = "inprocess"\n'
        '[[axes]]\nname = "tol"\nparameters = ["plant.alpha", "driver.tau_c"]\n'
        "random = { low = 0.8, high = 1.2, samples = 6, seed = 1, relative = true }\n"
    )
    spec = load_spec(path)
    assert heatmap_axes(spec) is None
    table = [
        {"cell": f"{s}{k}", "scenario": s, "tol": k, "settling_time_s": 3.0 + k, "status": "ok"}
        for s in spec.scenarios
        for k in range(6)
    ]
    written = write_figures(spec, table, tmp_path)
    assert [p.name for p in written] == ["hist_tol.png"]
    assert written[0].stat().st_size > 1000

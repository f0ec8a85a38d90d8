"""The benchmark: MPC step time, co-simulation speed and master overhead, with peers.

Measured in one run on one machine, written to ``bench.json`` and ``bench.md``:

* **MPC step** (:mod:`capsule_cosim.harness.bench.mpc`): every control step of the
  in-process closed loop of the benchmarked scenario's case, for N_p in
  :data:`~capsule_cosim.harness.bench.mpc.HORIZONS`: median, p99 and max over every
  step of every repetition, with the split into preparation (linearisation and QP
  data), ``OSQP.update`` and ``OSQP.solve``. Parameter values come from
  ``components/parameters/`` at run time.
* **Co-simulation** (:mod:`capsule_cosim.harness.bench.cosim`) of a paper scenario
  (default :data:`DEFAULT_SCENARIO` for 30 s: all six components, the EKF and the
  MPC): wall time of the simulation loop and real-time factor for this master's FMU
  and in-process backends; the master's overhead per component step; and the peers
  on the same ``.ssp``, libcosim (its own SSP loader, which reads each component's
  OSP ``StepSizeHint``) and ``fmpy.ssp.simulate_ssp``: wall-time ratios (this
  master's FMU backend / the peer: below 1 means this master is faster) and the
  largest pitch difference from this master.
* **Native physics** (:mod:`capsule_cosim.harness.bench.native`): the cost of one step
  of each native (C) FMU against its Python twin, and the FMU-backend real-time factor
  of the benchmarked paper scenario (default :data:`DEFAULT_SCENARIO`) with native
  physics against the same scenario with the Python FMUs.

Wall times are medians of the repetitions (:data:`FULL_REPS` by default; one with
``quick``, which also shortens the stop time to :data:`QUICK_STOP_S` so that it fits
in well under two minutes on two cores).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from capsule_cosim.harness.bench.cosim import bench_cosim, resolve_archive, sha256
from capsule_cosim.harness.bench.machine import load_average, machine_info
from capsule_cosim.harness.bench.mpc import HORIZONS, bench_mpc, mpc_parameters
from capsule_cosim.harness.bench.native import bench_native
from capsule_cosim.harness.bench.report import evaluate_goals, json_default, markdown
from capsule_cosim.harness.bench.sweep_scaling import bench_sweep_scaling
from capsule_cosim.harness.master import TimeError, UserError, to_fraction
from capsule_cosim.harness.run.control import check_projection
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, parse_name
from capsule_cosim.harness.ssp import load_scenario
from capsule_cosim.harness.workspace import prepare_out

DEFAULT_SCENARIO = "mpc_ekf_cam1_0to30"
FULL_STOP_S = 30.0
"""Co-simulation and closed-loop length of a full run, s."""
QUICK_STOP_S = 10.0
"""The same for a quick run, s."""
FULL_REPS = 5


@dataclass(frozen=True)
class BenchConfig:
    """What to benchmark.

    Attributes
    ----------
    out : Path
        Output folder (``bench.json``, ``bench.md``, ``profile_fmu.txt``).
    scenario : str
        Scenario name or ``.ssp`` path.
    quick : bool
        Smoke run: one repetition, :data:`QUICK_STOP_S` unless given.
    reps : int or None
        Repetitions (None: :data:`FULL_REPS`, or 1 when quick).
    stop_time : float or None
        Co-simulation stop time, s (None: :data:`FULL_STOP_S`, or :data:`QUICK_STOP_S`).
    peers : bool
        Run libcosim and ``fmpy.ssp`` too.
    profile : bool
        Also profile the FMU-backend run (cProfile).
    sweep : bool
        Measure the sweep scaling on Dask (1 and 2 workers).
    native : bool
        Measure native physics against Python (needs a C compiler, else skipped).
    confirmed : bool
        Run even if one run of the scenario is projected over an hour of wall time (as
        ``capsule-cosim run --yes``).
    """

    out: Path = Path("bench")
    scenario: str = DEFAULT_SCENARIO
    quick: bool = False
    reps: int | None = None
    stop_time: float | None = None
    peers: bool = True
    profile: bool = False
    sweep: bool = True
    native: bool = True
    confirmed: bool = False

    def repetitions(self) -> int:
        """Repetitions of each measurement."""
        return self.reps if self.reps is not None else (1 if self.quick else FULL_REPS)

    def stop(self) -> float:
        """Co-simulation and closed-loop length, s."""
        if self.stop_time is not None:
            return self.stop_time
        return QUICK_STOP_S if self.quick else FULL_STOP_S


def _scenario_info(archive: Path, stop: float, confirmed: bool) -> dict[str, Any]:
    """The scenario's entry of ``bench.json``; UserError if ``stop`` is off its base steps,
    or if one run to ``stop`` is projected over an hour and not ``confirmed``."""
    loaded = load_scenario(archive, backend="fmu")
    try:
        s = loaded.scenario
        # as ``capsule-cosim run`` refuses it: every engine would step past such a stop
        try:
            exact = to_fraction(stop)
        except TimeError as exc:
            raise UserError(f"--stop-time {stop:g}: {exc}") from None
        if ((exact - s.start_time) / s.base_step).denominator != 1:
            raise UserError(
                f"--stop-time {stop:g}: not a whole number of base steps of "
                f"{float(s.base_step):g} s after the start of {s.name}"
            )
        check_projection(loaded, exact, "fmu", confirmed)
        return {
            "name": s.name,
            "archive": str(archive),
            "archive_sha256": sha256(archive),
            "stop_time_s": stop,
            "ssd_stop_time_s": float(s.stop_time),
            "component_step_s": {c.name: float(c.step) for c in s.components},
        }
    finally:
        loaded.cleanup()


def _mpc_case(name: str) -> tuple[str, str]:
    """(strategy, maneuver) of the closed loop timed: the scenario's if MPC, else the default."""
    case = parse_name(name if name in SCENARIO_NAMES else DEFAULT_SCENARIO)
    return case if case[0].startswith("mpc") else parse_name(DEFAULT_SCENARIO)


def run_bench(config: BenchConfig) -> dict[str, Any]:
    """Run the benchmark, write ``bench.json`` and ``bench.md`` into ``config.out``.

    Returns
    -------
    dict
        The contents of ``bench.json``.

    Raises
    ------
    UserError
        Repetitions below 1, a stop time that is not positive and finite or not on the
        scenario's base steps, a scenario that is not an archive, an archive that
        changed while the benchmark started, or one run projected over an hour of wall
        time and not confirmed.
    """
    reps, stop = config.repetitions(), config.stop()
    if reps < 1:
        raise UserError(f"--reps {reps}: must be at least 1")
    if not (math.isfinite(stop) and stop > 0):
        raise UserError(f"--stop-time {stop:g}: must be a positive number of seconds")
    out = prepare_out(config.out)
    archive = resolve_archive(config.scenario)
    scenario = _scenario_info(archive, stop, config.confirmed)
    case = _mpc_case(scenario["name"])
    t_start = time.perf_counter()
    result: dict[str, Any] = {
        "schema": 2,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "quick": config.quick,
        "quick_note": (
            f"{reps} repetition(s) and a {stop:g} s stop time instead of {FULL_REPS} and "
            f"{FULL_STOP_S:g} s: a smoke run, not the reported figures"
            if config.quick
            else None
        ),
        "reps": reps,
        "machine": machine_info(),
        "scenario": scenario,
    }
    print(f"bench: MPC step, N_p in {HORIZONS}, {reps} x {stop:g} s", file=sys.stderr)
    result["mpc_case"] = f"{case[0]}_{case[1]}"
    result["mpc_stop_time_s"] = stop
    result["mpc_step_ms"] = bench_mpc(case, stop, reps)
    result["mpc_params"] = mpc_parameters(case)
    print(f"bench: co-simulation of {scenario['name']}, {reps} x {stop:g} s", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        # Every engine and repetition runs this one copy, even if the archive is rebuilt
        # meanwhile (its sha256 is recorded above).
        frozen = Path(tmp) / archive.name
        shutil.copyfile(archive, frozen)
        if sha256(frozen) != scenario["archive_sha256"]:
            raise UserError(f"file {archive}: changed while the benchmark started; run again")
        result.update(bench_cosim(frozen, stop, reps, config.peers, config.profile, Path(tmp), out))
    result["native"] = None
    if config.native:
        base = scenario["name"] if scenario["name"] in SCENARIO_NAMES else DEFAULT_SCENARIO
        with tempfile.TemporaryDirectory(prefix="native-bench-") as tmp:
            result["native"] = bench_native(base, stop, reps, config.quick, Path(tmp))
    result["sweep_scaling_2_workers"] = (
        bench_sweep_scaling(result["mpc_case"], config.quick) if config.sweep else None
    )
    result["machine"]["load_average_end"] = load_average()
    result["bench_wall_s"] = time.perf_counter() - t_start
    result["goals"] = evaluate_goals(result)
    (out / "bench.json").write_text(json.dumps(result, indent=2, default=json_default) + "\n")
    (out / "bench.md").write_text(markdown(result))
    return result

"""MPC step time: every control step of the in-process closed loop, timed.

The instrument is a subclass of the component, :class:`TimedMpc`: its ``compute`` (the
control-step hook :class:`components.controllers.MpcController` implements) times
the controller's own ``compute`` with ``perf_counter_ns`` and the thread's CPU time,
and its OSQP solver is wrapped so that each ``update`` and ``solve`` call is timed and
each solve's iterations and status are kept. The closed loop is
:func:`components.closed_loop.step_loop` over the blocks of
:func:`components.closed_loop.build_blocks`, with the timed controller in place of the
plain one: the same arithmetic as :func:`components.closed_loop.run_closed_loop`
without its recording. Nothing outside the bench's own objects is modified.

Per step the time splits into *prepare* (re-linearise with ``discretize_affine``,
discretise over T_s, fill the QP's matrix values, bounds and linear cost, and on a
step solved exactly the KKT or DAQP solve: the step less the OSQP calls), OSQP
``update`` and OSQP ``solve``. A step is solved exactly without OSQP
(``MpcParams.exact_solve``): by the KKT solve where no bound is active, by DAQP on
the QP over the inputs where one is. The share of exact steps, the share of those
with an active bound, and the times of any OSQP steps are reported beside the whole
distribution.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from capsule_cosim.components.closed_loop import (
    LoopConfig,
    build_blocks,
    paper_config,
    step_loop,
)
from capsule_cosim.components.controllers import MpcController
from capsule_cosim.components.parameters import MpcParams
from capsule_cosim.harness.master import UserError

HORIZONS = (10, 20, 30)
"""Prediction horizons N_p benchmarked."""
LOOP_STEP_S = 1e-3
"""Communication step of the closed loop, s (as ``run_closed_loop``)."""


@dataclasses.dataclass
class MpcSamples:
    """Per-step times of the MPC, ns, and OSQP iterations and statuses."""

    total: list[int] = dataclasses.field(default_factory=list)
    cpu: list[int] = dataclasses.field(default_factory=list)
    """Thread CPU time of each step, ns (excludes time the OS gave to other processes)."""
    update: list[int] = dataclasses.field(default_factory=list)
    solve: list[int] = dataclasses.field(default_factory=list)
    iterations: list[int] = dataclasses.field(default_factory=list)
    statuses: dict[str, int] = dataclasses.field(default_factory=dict)
    exact: list[bool] = dataclasses.field(default_factory=list)
    """Was the step solved exactly (no OSQP call)?"""
    active_set: list[bool] = dataclasses.field(default_factory=list)
    """Was it solved exactly with an active bound (by DAQP)?"""

    def prepare(self) -> list[int]:
        """Each step less its OSQP update and solve, ns (linearisation and QP data)."""
        return [t - u - s for t, u, s in zip(self.total, self.update, self.solve, strict=True)]


class TimedSolver:
    """An OSQP solver whose ``update`` and ``solve`` calls are timed into ``samples``.

    Parameters
    ----------
    solver : osqp.OSQP
        The set-up solver of a controller.
    samples : MpcSamples
        Where the times (added to the current step's entry), iterations and statuses go.
    """

    def __init__(self, solver: Any, samples: MpcSamples) -> None:
        self._solver = solver
        self._samples = samples

    def update(self, **kwargs: Any) -> Any:
        """``solver.update``, timed."""
        t0 = time.perf_counter_ns()
        r = self._solver.update(**kwargs)
        self._samples.update[-1] += time.perf_counter_ns() - t0
        return r

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        """``solver.solve``, timed; its iterations and status recorded."""
        t0 = time.perf_counter_ns()
        r = self._solver.solve(*args, **kwargs)
        s = self._samples
        s.solve[-1] += time.perf_counter_ns() - t0
        s.iterations.append(int(getattr(r.info, "iter", -1)))
        status = str(r.info.status)
        s.statuses[status] = s.statuses.get(status, 0) + 1
        return r

    def __getattr__(self, name: str) -> Any:
        return getattr(self._solver, name)


class TimedMpc(MpcController):
    """The MPC controller with each control step timed into ``samples``.

    Parameters
    ----------
    params : MpcParams
        Controller parameters.
    samples : MpcSamples
        Shared sample store (one entry per :meth:`compute`).
    """

    solver: Any
    """The controller's OSQP solver, wrapped in a :class:`TimedSolver`."""

    def __init__(self, params: MpcParams, samples: MpcSamples) -> None:
        super().__init__(params)
        self.samples = samples
        self.solver = TimedSolver(self.solver, samples)

    def compute(self, t: float) -> float:
        """The controller's pattern current command at ``t`` s, A, timed."""
        s = self.samples
        s.update.append(0)
        s.solve.append(0)
        exact, active = self.exact_solves, self.active_set_solves
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        r = super().compute(t)
        s.total.append(time.perf_counter_ns() - t0)
        s.cpu.append(time.thread_time_ns() - c0)
        s.exact.append(self.exact_solves > exact)
        s.active_set.append(self.active_set_solves > active)
        return r


def run_timed_loop(cfg: LoopConfig, stop: float, samples: MpcSamples) -> None:
    """Simulate the closed loop of ``cfg`` for ``stop`` s with the timed MPC."""
    if not isinstance(cfg.controller, MpcParams):
        raise UserError("MPC bench: the loop's controller is not an MPC")
    blocks = build_blocks(cfg)
    ctl = TimedMpc(cfg.controller, samples)
    blocks["controller"] = ctl
    ctl.u["theta_ref"] = cfg.theta_ref
    for k in range(round(stop / LOOP_STEP_S)):
        step_loop(blocks, k * LOOP_STEP_S, LOOP_STEP_S)


def stats_ms(ns: Sequence[int]) -> dict[str, float | None]:
    """Median, p99 and max of durations in ns, as ms (None for no samples)."""
    if not ns:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(ns, dtype=float) * 1e-6
    return {
        "median": float(np.median(a)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def bench_mpc(case: tuple[str, str], stop: float, reps: int) -> dict[str, Any]:
    """MPC step statistics per horizon over ``reps`` closed-loop runs of ``stop`` s.

    Parameters
    ----------
    case : (str, str)
        (strategy, maneuver) of :func:`components.closed_loop.paper_config`; an MPC
        strategy.
    stop : float
        Closed-loop run length, s.
    reps : int
        Runs per horizon.

    Returns
    -------
    dict
        ``{str(N_p): {median, p99, max, n, reps, rate_hz, median_per_rep, cpu_time,
        prepare, update, solve, osqp_iterations, osqp_status, exact_share, active_set_share,
        osqp_steps}}``; times in ms (``osqp_steps``: the steps OSQP solved).

    Raises
    ------
    UserError
        The case's controller is not an MPC.
    """
    out: dict[str, Any] = {}
    for n_p in HORIZONS:
        cfg = paper_config(*case)
        if not isinstance(cfg.controller, MpcParams):
            raise UserError(f"scenario case {case}: not an MPC controller")
        cfg = dataclasses.replace(cfg, controller=dataclasses.replace(cfg.controller, N_p=n_p))
        s = MpcSamples()
        per_rep_median: list[float | None] = []
        for _ in range(reps):
            k0 = len(s.total)
            run_timed_loop(cfg, stop, s)
            steps = s.total[k0:]
            per_rep_median.append(float(np.median(steps)) * 1e-6 if steps else None)
        entry: dict[str, Any] = dict(stats_ms(s.total))
        entry.update(
            n=len(s.total),
            reps=reps,
            rate_hz=cfg.controller.rate_hz,
            median_per_rep=per_rep_median,
            cpu_time=stats_ms(s.cpu),
            prepare=stats_ms(s.prepare()),
            update=stats_ms(s.update),
            solve=stats_ms(s.solve),
            osqp_iterations={
                "median": float(np.median(s.iterations)) if s.iterations else None,
                "max": int(max(s.iterations)) if s.iterations else None,
            },
            osqp_status=dict(s.statuses),
            exact_share=float(np.mean(s.exact)) if s.exact else None,
            active_set_share=float(np.mean(s.active_set)) if s.active_set else None,
            osqp_steps=stats_ms([t for t, e in zip(s.total, s.exact, strict=True) if not e]),
        )
        out[str(n_p)] = entry
    return out


def mpc_parameters(case: tuple[str, str]) -> dict[str, Any]:
    """The scalar parameters of the case's controller (``components/parameters/``)."""
    return {
        k: v
        for k, v in dataclasses.asdict(paper_config(*case).controller).items()
        if isinstance(v, (int, float, str))
    }

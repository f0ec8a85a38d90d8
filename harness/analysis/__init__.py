"""Linear analysis of the capsule pitch loop with python-control (paper III-V).

All built from the one dynamics model :mod:`components.dynamics`:

* ``linearise``: plant model, equilibria, operating points (poles, wn, zeta,
  controllability, observability), finite-difference Jacobian.
* ``mpc_gain``: the unconstrained MPC as a state feedback (condensed QP, its fixed
  point, the re-linearising gain).
* ``loop_case``: the loops analysed (:class:`LoopCase`, the paper's MPC cases).
* ``loop_sim`` and ``lifted_loop``: the exact linear periodic model of the simulated
  loop on its communication grid, its monodromy and spectral radius, and its linear
  time response.
* ``margins``: the lifted gain range and the LTI loop at the MPC rate for
  :func:`control.margin` and the Bode plot.
* ``stability_map``: the lifted verdict over MPC rate x camera rate.
* ``tables``, ``outputs`` and ``figures``: what ``capsule-cosim analyze`` writes.

The analysis API is re-exported here; ``outputs`` and ``figures`` (matplotlib) are
imported from their modules.
"""

from capsule_cosim.harness.analysis.lifted_loop import (
    LiftedLoop,
    lifted_loop,
    lifted_period,
    linear_response,
)
from capsule_cosim.harness.analysis.linearise import (
    I_MAX_A,
    MODES,
    OperatingPoint,
    equilibrium,
    finite_difference_jacobian,
    linear_plant,
    nonlinear_system,
    operating_point,
    operating_points,
    pattern_mode,
    plant_model,
)
from capsule_cosim.harness.analysis.loop_case import (
    COMM_STEP_S,
    ESTIMATORS,
    PAPER_CASES,
    LoopCase,
    paper_case,
)
from capsule_cosim.harness.analysis.loop_sim import LinearLoopSim, MeasurementRecord
from capsule_cosim.harness.analysis.margins import (
    EquivalentDelays,
    LoopMargins,
    equivalent_delays,
    lifted_gain_margin,
    loop_margins,
    loop_transfer,
    sampled_delayed_output,
)
from capsule_cosim.harness.analysis.mpc_gain import (
    CondensedQp,
    MpcFeedback,
    condensed_qp,
    mpc_feedback,
    mpc_fixed_point,
    mpc_gain,
    mpc_ltv_gain,
    mpc_period,
    mpc_unconstrained_input,
)
from capsule_cosim.harness.analysis.stability_map import (
    DEFAULT_CAMERA_RATES,
    DEFAULT_MPC_RATES,
    map_case,
    stability_map,
)
from capsule_cosim.harness.analysis.tables import (
    PaperCaseTable,
    paper_case_rows,
    write_csv,
)

__all__ = [
    "COMM_STEP_S",
    "DEFAULT_CAMERA_RATES",
    "DEFAULT_MPC_RATES",
    "ESTIMATORS",
    "I_MAX_A",
    "MODES",
    "PAPER_CASES",
    "CondensedQp",
    "EquivalentDelays",
    "LiftedLoop",
    "LinearLoopSim",
    "LoopCase",
    "LoopMargins",
    "MeasurementRecord",
    "MpcFeedback",
    "OperatingPoint",
    "PaperCaseTable",
    "condensed_qp",
    "equilibrium",
    "equivalent_delays",
    "finite_difference_jacobian",
    "lifted_gain_margin",
    "lifted_loop",
    "lifted_period",
    "linear_plant",
    "linear_response",
    "loop_margins",
    "loop_transfer",
    "map_case",
    "mpc_feedback",
    "mpc_fixed_point",
    "mpc_gain",
    "mpc_ltv_gain",
    "mpc_period",
    "mpc_unconstrained_input",
    "nonlinear_system",
    "operating_point",
    "operating_points",
    "paper_case",
    "paper_case_rows",
    "pattern_mode",
    "plant_model",
    "sampled_delayed_output",
    "stability_map",
    "write_csv",
]

"""Linear analysis of the capsule pitch loop with python-control (paper III-V).

All built from the one dynamics model :mod:`components.dynamics`:

* ``linearise``: plant model, equilibria, operating points (poles, wn, zeta,
  controllability, observability), finite-difference Jacobian.
* ``mpc_gain``: the unconstrained MPC as a state feedback at its steady state
  (condensed QP with the input target, linearised at the reference equilibrium; the
  gains on the estimate, the command in force and the disturbance estimate).
* ``loop_case``: the loops analysed (:class:`LoopCase`, the paper's MPC cases).
* ``loop_sim`` and ``lifted_loop``: the exact linear periodic model of the simulated
  loop on its communication grid (with the estimators' low-pass and the disturbance
  estimate as states), its monodromy and spectral radius, and its linear time response.
* ``margins``: the lifted gain range and delay margins (plant input, measurement
  path), and the LTI loop at the MPC rate for :func:`control.margin` and the Bode plot.
* ``settling``: the predicted settling time from the decay rate and the initial
  deviation.
* ``stability_map``: the lifted verdict and margins over MPC rate x camera rate.
* ``tables``, ``outputs`` and ``figures``: what ``capsule-cosim analyze`` writes.

The analysis API is re-exported here; ``outputs`` and ``figures`` (matplotlib) are
imported from their modules.
"""

from capsule_cosim.harness.analysis.envelope import (
    envelope_cell,
    envelope_summary,
    operating_envelope,
)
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
from capsule_cosim.harness.analysis.loop_sim import (
    LinearLoopSim,
    MeasurementRecord,
    low_pass_step,
)
from capsule_cosim.harness.analysis.margins import (
    DELAY_PATHS,
    EquivalentDelays,
    LoopMargins,
    confirmed_margins,
    delay_margin,
    equivalent_delays,
    filtered_plant,
    lifted_gain_margin,
    loop_margins,
    loop_transfer,
    sampled_delayed_output,
    with_measurement_delay,
)
from capsule_cosim.harness.analysis.mpc_gain import (
    CondensedQp,
    MpcFeedback,
    condensed_qp,
    hold_current,
    mpc_feedback,
    mpc_fixed_point,
    mpc_gain,
    mpc_ltv_gain,
    mpc_period,
    mpc_unconstrained_input,
)
from capsule_cosim.harness.analysis.settling import (
    TRIAL_S,
    SettlingPrediction,
    path_operating_points,
    predict_settling,
)
from capsule_cosim.harness.analysis.stability_map import (
    DEFAULT_CAMERA_RATES,
    DEFAULT_MPC_RATES,
    map_case,
    map_row,
    stability_map,
)
from capsule_cosim.harness.analysis.tables import (
    MAP_DELAY_SEARCH_S,
    PAPER_DELAY_SEARCH_S,
    PaperCaseTable,
    margin_columns,
    paper_case_rows,
    write_csv,
)

__all__ = [
    "COMM_STEP_S",
    "DEFAULT_CAMERA_RATES",
    "DEFAULT_MPC_RATES",
    "DELAY_PATHS",
    "ESTIMATORS",
    "I_MAX_A",
    "MAP_DELAY_SEARCH_S",
    "MODES",
    "PAPER_CASES",
    "PAPER_DELAY_SEARCH_S",
    "TRIAL_S",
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
    "SettlingPrediction",
    "condensed_qp",
    "confirmed_margins",
    "delay_margin",
    "envelope_cell",
    "envelope_summary",
    "equilibrium",
    "equivalent_delays",
    "filtered_plant",
    "finite_difference_jacobian",
    "hold_current",
    "lifted_gain_margin",
    "lifted_loop",
    "lifted_period",
    "linear_plant",
    "linear_response",
    "loop_margins",
    "loop_transfer",
    "low_pass_step",
    "map_case",
    "map_row",
    "margin_columns",
    "mpc_feedback",
    "mpc_fixed_point",
    "mpc_gain",
    "mpc_ltv_gain",
    "mpc_period",
    "mpc_unconstrained_input",
    "nonlinear_system",
    "operating_envelope",
    "operating_point",
    "operating_points",
    "paper_case",
    "paper_case_rows",
    "path_operating_points",
    "pattern_mode",
    "plant_model",
    "predict_settling",
    "sampled_delayed_output",
    "stability_map",
    "with_measurement_delay",
    "write_csv",
]

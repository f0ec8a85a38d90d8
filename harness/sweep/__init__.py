"""Design-space sweeps and Monte-Carlo runs of a scenario, on Dask distributed.

A sweep specification (:mod:`.spec`, TOML; the axes' values by :mod:`.values`) names
base scenarios, axes of parameter or event values, seeds, the metrics and the stop
time; :mod:`.cells` checks it against the scenarios and expands it into cells, each one
whole run; :mod:`.runner` runs them on a local cluster of processes or on a cluster by
address, each task executing :func:`.worker.run_cell`; :mod:`.table` writes the results
as they complete (Parquet and CSV) and lets a rerun skip the finished cells;
:mod:`.figures` draws the heatmaps, the histograms over seeds and the simulated
stability map beside the lifted one.
"""

from capsule_cosim.harness.sweep.cells import Cell, Payload, columns, expand, prepare_bases
from capsule_cosim.harness.sweep.runner import SweepOutcome, dask_client, run_sweep
from capsule_cosim.harness.sweep.spec import METRICS, SweepSpec, load_spec, spec_from_dict
from capsule_cosim.harness.sweep.table import read_results
from capsule_cosim.harness.sweep.worker import CellSettings, run_cell

__all__ = [
    "METRICS",
    "Cell",
    "CellSettings",
    "Payload",
    "SweepOutcome",
    "SweepSpec",
    "columns",
    "dask_client",
    "expand",
    "load_spec",
    "prepare_bases",
    "read_results",
    "run_cell",
    "run_sweep",
    "spec_from_dict",
]

"""The co-simulation master, in libcosim's parts.

``timebase`` (exact rational time), ``slaves`` (the component instances: FMU and
in-process backends), the execution (owns time; calls the manipulators, then the
observers, then the algorithm), the multi-rate algorithm (links and exchange order),
manipulators (timed events), observers (recording, streamed to sinks as the run goes),
the step watchdog and the isolation of FMUs in child processes. It knows nothing of
SSP files, of the paper or of the command line.
"""

from capsule_cosim.harness.master.algorithm import (
    EXCHANGES,
    Exchange,
    Link,
    MultiRateAlgorithm,
)
from capsule_cosim.harness.master.errors import UserError
from capsule_cosim.harness.master.execution import Execution
from capsule_cosim.harness.master.fmu_slave import FmuSlave
from capsule_cosim.harness.master.isolation import ProcessSlave
from capsule_cosim.harness.master.manipulators import Manipulator, ScheduledEvents, TimedEvent
from capsule_cosim.harness.master.observers import (
    CsvSink,
    Observer,
    RowSink,
    TimeSeriesObserver,
)
from capsule_cosim.harness.master.slaves import (
    BlockSlave,
    ParamValue,
    Slave,
    SlaveError,
)
from capsule_cosim.harness.master.timebase import (
    TimeBase,
    TimeError,
    communication_points,
    format_seconds,
    gcd,
    rate_to_period,
    to_fraction,
)
from capsule_cosim.harness.master.variables import Variable, block_variables, read_fmu_variables
from capsule_cosim.harness.master.watchdog import (
    DEFAULT_STEP_TIMEOUT_S,
    Hang,
    StepTimeout,
    StepWatchdog,
)

__all__ = [
    "DEFAULT_STEP_TIMEOUT_S",
    "EXCHANGES",
    "BlockSlave",
    "CsvSink",
    "Exchange",
    "Execution",
    "FmuSlave",
    "Hang",
    "Link",
    "Manipulator",
    "MultiRateAlgorithm",
    "Observer",
    "ParamValue",
    "ProcessSlave",
    "RowSink",
    "ScheduledEvents",
    "Slave",
    "SlaveError",
    "StepTimeout",
    "StepWatchdog",
    "TimeBase",
    "TimeError",
    "TimeSeriesObserver",
    "TimedEvent",
    "UserError",
    "Variable",
    "block_variables",
    "communication_points",
    "format_seconds",
    "gcd",
    "rate_to_period",
    "read_fmu_variables",
    "to_fraction",
]

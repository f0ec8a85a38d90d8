"""The slave abstraction: one component instance the master steps, with two backends.

* :class:`BlockSlave` runs the plain-Python :class:`components.base.Block` in-process;
* :class:`capsule_cosim.harness.master.fmu_slave.FmuSlave` runs an FMI 2.0
  co-simulation FMU through FMPy.

Both expose the same calls: the master binds the connected inputs and the observed
outputs once (:meth:`Slave.bind`), then per step passes the input values as one list
and reads the outputs as one list. All values travel as Python floats; Integer
variables are converted at the FMU boundary (exactly, for |n| < 2^53). The variables of
a slave's model come from :mod:`capsule_cosim.harness.master.variables`.

Every slave counts its steps in :attr:`Slave.beat` (odd while a step is under way),
which a watchdog thread reads to find a step that does not return
(:mod:`capsule_cosim.harness.master.watchdog`).
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence

from capsule_cosim.components.base import Block
from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.master.variables import Variable, block_variables

ParamValue = float | int | str | bool


class SlaveError(RuntimeError):
    """A slave failed: names the component, the simulation time and the slave's message.

    Attributes
    ----------
    component : str
        Instance name in the scenario.
    time : float
        Communication point at which the call failed, s (NaN during set-up).
    detail : str
        The component's own message (for an FMU, its logged messages).
    """

    def __init__(self, component: str, time: float, detail: str) -> None:
        where = "during set-up" if math.isnan(time) else f"at t = {time:.6f} s"
        super().__init__(f"component {component} failed {where}: {detail}")
        self.component = component
        self.time = time
        self.detail = detail


class Slave(ABC):
    """One component instance.

    Parameters
    ----------
    name : str
        Instance name (the SSD component name).
    """

    beat: int
    """Incremented on entering and on leaving :meth:`do_step` (odd: inside a step)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.inputs: tuple[str, ...] = ()
        self.outputs: tuple[str, ...] = ()
        self.beat = 0

    @property
    @abstractmethod
    def variables(self) -> Mapping[str, Variable]:
        """The model's variables by name."""

    @abstractmethod
    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        """Instantiate and initialise with parameter and input start values."""

    def bind(self, inputs: Sequence[str], outputs: Sequence[str]) -> None:
        """Fix the inputs :meth:`set_inputs` takes and the outputs :meth:`get_outputs` gives."""
        self.inputs = tuple(inputs)
        self.outputs = tuple(outputs)

    @abstractmethod
    def set_inputs(self, values: Sequence[float]) -> None:
        """Set the bound inputs, in :attr:`inputs` order."""

    @abstractmethod
    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` s; raises :class:`SlaveError` on failure."""

    @abstractmethod
    def get_outputs(self) -> list[float]:
        """The bound outputs, in :attr:`outputs` order."""

    @abstractmethod
    def set_value(self, name: str, value: float) -> None:
        """Set one variable now (a timed event on an unconnected input or a tunable)."""

    @abstractmethod
    def get_value(self, name: str) -> float:
        """Read one variable now."""

    def terminate(self) -> None:  # noqa: B027 - optional hook
        """End the run and free resources."""

    def discard(self) -> None:  # noqa: B027 - optional hook
        """Release what can be released without calling the component (it may be hung)."""


class BlockSlave(Slave):
    """In-process backend: a :class:`components.base.Block` from the registry.

    Parameters
    ----------
    name : str
        Instance name.
    model : str
        Registry model name (``components.registry.COMPONENTS``).
    """

    def __init__(self, name: str, model: str) -> None:
        super().__init__(name)
        if model not in COMPONENTS:
            raise KeyError(model)
        self.ctype = COMPONENTS[model]
        self._variables = block_variables(self.ctype)
        self.block: Block | None = None

    @property
    def variables(self) -> Mapping[str, Variable]:
        return self._variables

    def setup(self, start_values: Mapping[str, ParamValue], start_time: float) -> None:
        params = {k: v for k, v in start_values.items() if self._variables[k].causality != "input"}
        try:
            self.block = self.ctype.make(**params)  # type: ignore[arg-type]
        except (KeyError, ValueError, OSError) as exc:
            raise SlaveError(self.name, math.nan, str(exc)) from exc
        for k, v in start_values.items():
            if self._variables[k].causality == "input":
                self.block.u[k] = float(v)
        try:
            self.block.check_start(start_time)
        except ValueError as exc:
            raise SlaveError(self.name, math.nan, str(exc)) from exc

    def set_inputs(self, values: Sequence[float]) -> None:
        u = self._block.u
        for name, v in zip(self.inputs, values, strict=True):
            u[name] = v

    @property
    def _block(self) -> Block:
        if self.block is None:
            raise RuntimeError(f"slave {self.name} is not set up")
        return self.block

    def do_step(self, t: float, h: float) -> None:
        self.beat += 1
        try:
            self._block.do_step(t, h)
        except Exception as exc:  # the component's own error, with the time
            raise SlaveError(self.name, t, f"{type(exc).__name__}: {exc}") from exc
        finally:
            self.beat += 1

    def get_outputs(self) -> list[float]:
        y = self._block.y
        return [y[n] for n in self.outputs]

    def set_value(self, name: str, value: float) -> None:
        b = self._block
        if name in b.u:
            b.u[name] = float(value)
        elif name in b.y:
            b.y[name] = float(value)
        else:
            try:
                b.tune(name, value)  # a tunable parameter, as its FMU takes it
            except ValueError as exc:
                raise SlaveError(self.name, math.nan, f"setting {name}: {exc}") from exc

    def get_value(self, name: str) -> float:
        b = self._block
        if name in b.u:
            return b.u[name]
        if name in b.y:
            return b.y[name]
        return float(getattr(b.params, name))  # type: ignore[attr-defined]

    def terminate(self) -> None:
        """Release what the Block holds outside the process (its ``close``, if it has one:
        the LabVIEW link says bye to its peer, as its FMU does at fmi2Terminate)."""
        close = getattr(self.block, "close", None)
        if callable(close):
            with contextlib.suppress(Exception):
                close()

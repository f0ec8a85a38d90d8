"""Put another FMU into a scenario's slot: ``capsule-cosim swap``.

:func:`swap` checks the FMU against the slot's contract (:mod:`.slots`), then writes a
new archive in which the slot's component has the new FMU as its source and an
``.ssv`` of the new FMU's parameters at their defaults, plus the start values the
scenario gave the slot's contract inputs (the controller's ``theta_ref``: a set-point
belongs to the scenario, not to the component). Everything else (the other
components, their parameters, the connections, timed events and recording) is kept;
connectors of the old component that the new FMU lacks (ports beyond the contract),
or has with another causality or type, are dropped with their connections, events and
recorded variables, and so are the inputs of other components that only those
connections drove (they take their start values), each with one line in the log. The
new archive is loaded once, as ``capsule-cosim run`` will.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path, PurePosixPath

from capsule_cosim.harness.master import TimeError, UserError, to_fraction
from capsule_cosim.harness.scenarios.resolve import pack_checked, resolve
from capsule_cosim.harness.scenarios.slots import (
    SlotFit,
    check_slot,
    replaced_component,
    slot_component,
    unconnected_inputs_dropped,
)
from capsule_cosim.harness.ssp import load_scenario, write_sources
from capsule_cosim.harness.ssp.models import check_fmu_binary
from capsule_cosim.harness.workspace import log_stderr, prepare_out


@dataclass(frozen=True)
class Swapped:
    """What :func:`swap` wrote.

    Attributes
    ----------
    archive : Path
        The new ``.ssp``.
    component : str
        The component (instance) that was replaced.
    fit : SlotFit
        The contract check of the new FMU.
    dropped : tuple of str
        Connectors, connections, events and recorded variables removed with it.
    """

    archive: Path
    component: str
    fit: SlotFit
    dropped: tuple[str, ...]


def swap(
    scenario: str,
    slot: str,
    fmu: Path | str,
    out: Path | str,
    step: str | None = None,
    log: Callable[[str], None] = log_stderr,
) -> Swapped:
    """Write ``out``: the scenario with the FMU ``fmu`` in ``slot``.

    Parameters
    ----------
    scenario : str
        A ``.ssp`` archive or a paper scenario name (built and packed if needed).
    slot : str
        The slot to fill (plant, driver, imu, camera, estimator, controller).
    fmu : Path or str
        The new FMU; it must fit the slot's contract.
    out : Path or str
        The new ``.ssp``; its stem is the new scenario's name.
    step : str, optional
        Communication step of the new component, s (default: the slot's present step).
    log : callable
        Receives one line per build action and per dropped reference.

    Returns
    -------
    Swapped
        The archive and what was done.

    Raises
    ------
    UserError
        If the FMU does not fit (one line per mismatch) or the inputs are bad.
    """
    fmu, out = Path(fmu), Path(out)
    if out.suffix != ".ssp":
        raise UserError(f"--out {out}: the new scenario must be a .ssp file")
    if out.is_dir():
        raise UserError(f"--out {out}: is a folder, not a .ssp file")
    prepare_out(out.parent, f"--out {out}: its folder")
    fit = check_slot(fmu, slot).require()
    # The new archive is loaded before it is written: an FMU that cannot run here stops
    # the swap now, naming the FMU.
    check_fmu_binary(fmu, fit.model, "--fmu", str(fmu))
    archive = resolve(scenario, "fmu", log)
    loaded = load_scenario(archive, backend="fmu")
    try:
        s = loaded.scenario
        old = slot_component(s, slot, loaded.label)
        member = f"resources/{fmu.name}"
        clash = [c.name for c in s.components if c.source == member and c is not old]
        if clash:
            raise UserError(
                f"FMU {fmu}: {member} is already the source of {', '.join(clash)}; rename the file"
            )
        new_step = old.step
        if step is not None:
            try:
                new_step = to_fraction(step)
            except TimeError as exc:
                raise UserError(f"--step {step}: {exc}") from None
            if new_step <= 0:
                raise UserError(f"--step {step}: a communication step must be positive")
        # an old connector is kept only where the FMU has its name, causality and type
        # (the EKF's output age is no input age of a controller, and the reverse)
        ports = set(fit.ports)
        inputs = {p.name for p in fit.checked if p.causality == "input"}
        start_inputs = tuple((k, v) for k, v in old.parameters if k in inputs)
        given = {k for k, _ in start_inputs}
        new = replace(
            old,
            source=member,
            step=Fraction(new_step),
            connectors=tuple(k for k in old.connectors if (k.name, k.kind, k.type) in ports),
            parameters=tuple((k, v) for k, v in fit.parameters if k not in given) + start_inputs,
            description=fit.description or fit.model,
        )
        swapped, dropped = replaced_component(s, old, new)
        swapped, unconnected = unconnected_inputs_dropped(swapped, s)
        swapped = replace(
            swapped,
            name=out.stem,
            description=f"{s.description}; {slot}: {fit.model} ({fmu.name})",
        )
        for line in dropped:
            log(f"dropped {line} ({fit.model} has no such input or output of that type)")
        for line in unconnected:
            log(f"dropped {line} (no longer connected: it takes its start value)")
        dropped += unconnected
        with tempfile.TemporaryDirectory(prefix="capsule-cosim-swap-") as tmp:
            src, fmus = Path(tmp) / "src", Path(tmp) / "fmus"
            fmus.mkdir()
            write_sources(swapped, src)
            for c in swapped.components:
                name = PurePosixPath(c.source).name
                origin = fmu if c is new else loaded.fmus[c.name]
                shutil.copyfile(origin, fmus / name)
            pack_checked(src, out, fmus)
    finally:
        loaded.cleanup()
    return Swapped(out, old.name, fit, tuple(dropped))

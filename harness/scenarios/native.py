"""The paper scenarios with native physics: ``<paper name>_native``.

``mpc_ekf_cam1_0to30_native`` is ``mpc_ekf_cam1_0to30`` with the plant, driver, IMU
and camera slots filled by the native (C) FMUs of :mod:`capsule_cosim.harness.fmu.native`
(``CapsulePlantNative``, ``CurrentDriverNative``, ``ImuNative``, ``CameraNative``); the
estimator and the controller stay the Python FMUs. Each slot is swapped as
``capsule-cosim swap`` swaps a user's FMU (:func:`.slots.replaced_component`), but the
component keeps the scenario's parameter values, steps and connectors: a native FMU has
its Python twin's variables, so nothing is dropped and the ``.ssv`` files are the
paper scenario's. The variants are derived from the catalogue at resolve time, so
they have no committed source folder.
"""

from __future__ import annotations

import dataclasses

from capsule_cosim.components.registry import COMPONENTS
from capsule_cosim.harness.fmu.native import NATIVE_MODELS
from capsule_cosim.harness.scenarios.catalogue import SCENARIO_NAMES, paper_scenario
from capsule_cosim.harness.scenarios.slots import replaced_component, slot_component
from capsule_cosim.harness.ssp import Scenario

NATIVE_SUFFIX = "_native"
"""Suffix of a paper scenario's name that selects its native-physics variant."""

NATIVE_NAMES = tuple(f"{name}{NATIVE_SUFFIX}" for name in SCENARIO_NAMES)
"""The eight paper scenarios with native physics, in the paper's order."""

NATIVE_SLOTS: dict[str, str] = {
    COMPONENTS[m.component].role: m.name for m in NATIVE_MODELS.values()
}
"""Slot -> native model identifier (plant, driver, imu, camera)."""


def base_name(name: str) -> str:
    """``'mpc_cam30_0to30_native'`` -> ``'mpc_cam30_0to30'`` (ValueError if not native)."""
    if name not in NATIVE_NAMES:
        raise ValueError(f"unknown native scenario {name!r}; expected one of {NATIVE_NAMES}")
    return name.removesuffix(NATIVE_SUFFIX)


def with_native_physics(s: Scenario, name: str) -> Scenario:
    """``s`` with every slot of :data:`NATIVE_SLOTS` filled by its native FMU.

    Parameters
    ----------
    s : Scenario
        A scenario of the six-component loop (a paper scenario).
    name : str
        Name of the new scenario.

    Returns
    -------
    Scenario
        The same components, parameters, steps, connections and recording; only the
        four components' ``source`` (``resources/<Model>Native.fmu``) and description
        differ.
    """
    for slot, model in NATIVE_SLOTS.items():
        old = slot_component(s, slot, s.name)
        new = dataclasses.replace(
            old,
            source=f"resources/{model}.fmu",
            description=f"{old.description} (native C FMU)",
        )
        s, dropped = replaced_component(s, old, new)
        if dropped:  # a native FMU has its twin's connectors: nothing can be dropped
            raise RuntimeError(f"{name}: {model} lacks connectors of {old.name}: {dropped}")
    return dataclasses.replace(
        s,
        name=name,
        description=f"{s.description}; native (C) plant, drivers, IMU and camera",
    )


def native_scenario(name: str) -> Scenario:
    """One of :data:`NATIVE_NAMES`: its paper scenario with native physics."""
    return with_native_physics(paper_scenario(base_name(name)), name)

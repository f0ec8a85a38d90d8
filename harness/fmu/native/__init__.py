"""Python-free (C) FMUs of the plant, the current drivers, the IMU and the camera.

Each native FMU has the variables, units, defaults and behaviour of the Python FMU of
the same component (``<Name>Native`` beside ``<Name>``); its C source is generated from
:mod:`components.parameters`, the component registry and the committed actuation table
(:mod:`.codegen`), compiled with the system C compiler and packaged with its sources
and the FMI 2.0 headers (:mod:`.build`), so tools without an embedded Python can
import it.
"""

from capsule_cosim.harness.fmu.native.build import (
    FMI2_DIR,
    NativeBuild,
    NativeBuildError,
    build_native_fmu,
    build_native_fmus,
    compiler,
    platform_folder,
    skip_reason,
)
from capsule_cosim.harness.fmu.native.codegen import NATIVE_MODELS, NativeModel

__all__ = [
    "FMI2_DIR",
    "NATIVE_MODELS",
    "NativeBuild",
    "NativeBuildError",
    "NativeModel",
    "build_native_fmu",
    "build_native_fmus",
    "compiler",
    "platform_folder",
    "skip_reason",
]

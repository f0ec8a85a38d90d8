"""Test-suite set-up: one BLAS thread, and every build output in a temporary folder."""

import os
import shutil
import tempfile

# One BLAS thread: the models use tiny matrices, and a thread pool oversubscribes the
# two cores (see the Makefile). Set before numpy is imported by any test module.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# FMUs and packed archives go to a private workspace, never into the checkout; it is
# inherited by the command-line runs the tests start.
_OUTPUTS = tempfile.mkdtemp(prefix="capsule-cosim-tests-")
os.environ["CAPSULE_COSIM_CACHE"] = _OUTPUTS


def pytest_unconfigure(config: object) -> None:
    """Remove the private workspace."""
    shutil.rmtree(_OUTPUTS, ignore_errors=True)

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


# The session's one run of the paper's eight scenarios over the 20 s trial, shared by
# every test that needs their metrics or trajectories. Imported after the environment
# above is set, which numpy and the workspace read.
import pytest  # noqa: E402

from capsule_cosim.harness.paper.reproduce import Reproduction, reproduce  # noqa: E402


@pytest.fixture(scope="session")
def paper_reproduction(tmp_path_factory: pytest.TempPathFactory) -> Reproduction:
    """The default reproduction: the eight scenarios with their own stop time (the 20 s
    trial), in-process backend, two workers, the report in a temporary folder."""
    out = tmp_path_factory.mktemp("reproduce_full")
    return reproduce(out, backend="inprocess", jobs=2, show_progress=False, log=lambda _: None)


@pytest.fixture(scope="session")
def bad_input_base(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, object]:
    """The good inputs the bad-input cases spoil (``tests/bad_input_cases.py``): a
    scenario's sources and its archive."""
    from bad_input_cases import good_inputs

    return good_inputs(tmp_path_factory)

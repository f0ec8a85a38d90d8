"""Test-suite set-up."""

import os

# One BLAS thread: the models use tiny matrices, and a thread pool oversubscribes the
# two cores (see the Makefile). Set before numpy is imported by any test module.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import os

# One BLAS thread per process: the suite runs in parallel workers (pytest-xdist), one a core;
# BLAS threads on top of them would fight over the cores (measured: the certificate's
# soundness test takes 2.3x longer with two workers of two threads each).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# The suite runs a fixed set of examples (reproducible, here and in CI);
# SYMGBT_EXPLORE=1 lets hypothesis search for new ones.
settings.register_profile("fixed", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile("explore" if os.environ.get("SYMGBT_EXPLORE") else "fixed")


@pytest.fixture(scope="session", autouse=True)
def _kernel_cache(tmp_path_factory):
    """Compiled kernels of the test session go to a fresh directory, never the work tree;
    the workers of one parallel session (pytest-xdist) share it (the cache's writes are
    atomic), so that each kernel is compiled once."""
    mp = pytest.MonkeyPatch()
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = shared / "kernels"
    path.mkdir(exist_ok=True)
    mp.setenv("SYMGBT_CACHE_DIR", str(path))
    yield
    mp.undo()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

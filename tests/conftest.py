import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _kernel_cache(tmp_path_factory):
    """Compiled kernels of the test session go to a fresh directory, never the work tree."""
    mp = pytest.MonkeyPatch()
    mp.setenv("SYMGBT_CACHE_DIR", str(tmp_path_factory.mktemp("kernels")))
    yield
    mp.undo()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)

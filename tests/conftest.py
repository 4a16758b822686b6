import os

import numpy as np
import pytest
from hypothesis import settings

# The suite runs a fixed set of examples (reproducible, here and in CI);
# SYMGBT_EXPLORE=1 lets hypothesis search for new ones.
settings.register_profile("fixed", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile("explore" if os.environ.get("SYMGBT_EXPLORE") else "fixed")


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

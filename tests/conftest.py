import os

import numpy as np
import pytest
from hypothesis import settings

# CI runs a fixed set of examples (reproducible); local runs explore new ones.
settings.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    settings.load_profile("ci")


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

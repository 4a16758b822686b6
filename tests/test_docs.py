import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_docs_build_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    out = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         str(ROOT / "docs"), str(tmp_path / "html")],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    for page in ("index", "quickstart", "concepts", "guide", "results", "reproducibility",
                 "api"):
        assert (tmp_path / "html" / f"{page}.html").exists()
    api = (tmp_path / "html" / "api.html").read_text()
    for name in ("symgbt.planners.plan", "symgbt.montecarlo.evaluate", "symgbt.planners.SST",
                 "symgbt.io.load_toml", "symgbt.plotting.plot_barriers"):
        assert f'id="{name}"' in api, name

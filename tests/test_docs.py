import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def html(tmp_path_factory):
    pytest.importorskip("sphinx")
    out = tmp_path_factory.mktemp("docs") / "html"
    run = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
         str(ROOT / "docs"), str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return out


def test_the_pages_read_offline_with_tables_figures_and_formulas(html):
    """What a reader sees without a network: tables as tables, the figures on the pages,
    formulas rendered when the pages were built (MathML), and no script from elsewhere."""
    import re

    results = (html / "results.html").read_text()
    assert results.count("<table") >= 8             # Table I, II-III, certified, ..., RRBT
    assert "<pre>| system | env" not in results and "|---|" not in results
    images = re.findall(r'<img[^>]+src="([^"]+)"', results)
    for name in ("ct_vs_dt.png", "environments.png", "bars_time.png", "bars_cost.png",
                 "gbt_scenes.png"):
        src = next(i for i in images if i.endswith(name))
        assert (html / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for page in html.glob("*.html"):
        text = page.read_text()
        assert "\\(" not in text and "\\[" not in text, page.name     # no raw LaTeX
        assert not re.search(r'<script[^>]+src="(https?:)?//', text), page.name
    concepts = (html / "concepts.html").read_text()
    assert concepts.count("<math") >= 50
    assert "<msqrt>" in concepts and "<mover" in concepts     # √(αᵀΓα), x̄ and ḣ as MathML


def test_docs_build_without_warnings(html):
    for page in ("index", "quickstart", "concepts", "guide", "results", "reproducibility",
                 "api"):
        assert (html / f"{page}.html").exists()
    api = (html / "api.html").read_text()
    for name in ("symgbt.planners.plan", "symgbt.montecarlo.evaluate", "symgbt.planners.SST",
                 "symgbt.io.load_toml", "symgbt.plotting.plot_barriers"):
        assert f'id="{name}"' in api, name

import os
import subprocess
import sys
from pathlib import Path

import pytest

import symgbt as sg
from symgbt.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_version_through_entry_point(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"symgbt {sg.__version__}"


def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "symgbt"
    out = subprocess.run([str(exe), "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"symgbt {sg.__version__}"


@pytest.mark.parametrize("script", sorted((ROOT / "examples").glob("*.py")), ids=lambda p: p.name)
def test_example_runs_quick(script, tmp_path, monkeypatch):
    """Every example as a script (``__main__``, its own argv, ``SYMGBT_QUICK=1``), in this
    process so that symgbt and matplotlib are imported once (the quickstart also runs as its
    own process below)."""
    import runpy

    import matplotlib.pyplot as plt

    monkeypatch.setenv("SYMGBT_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(script), "--out", str(tmp_path)])
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        plt.close("all")
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_an_example_runs_as_its_own_process(tmp_path):
    script = ROOT / "examples" / "quickstart.py"
    env = dict(os.environ, SYMGBT_QUICK="1", MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], env=env,
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "quickstart.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_scripts_options_read_out_quick_and_seed_and_ignore_the_rest(tmp_path, monkeypatch):
    monkeypatch.delenv("SYMGBT_QUICK", raising=False)
    o = sg.experiments.script_options("Title.\n\nMore.", [
        "--out", str(tmp_path / "d"), "--seed", "4", "-f", "kernel.json"])
    assert o.out.is_dir() and o.quick is False and o.seed == 4
    monkeypatch.setenv("SYMGBT_QUICK", "1")
    assert sg.experiments.script_options(None, ["--out", str(tmp_path / "e")]).quick is True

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
def test_example_runs_quick(script, tmp_path):
    env = dict(os.environ, SYMGBT_QUICK="1", MPLBACKEND="Agg")
    out = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], env=env,
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    pngs = list(tmp_path.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)

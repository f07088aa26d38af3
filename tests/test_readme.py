"""The README's example runs and its claims hold; the demo command works."""

from __future__ import annotations

import pathlib
import re
import subprocess
import sys

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(capsys):
    code = re.search(r"## Example.*?```python\n(.*?)```", README.read_text(), re.S).group(1)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    assert scope["tube"].lower.shape == (201, 6)
    assert scope["tube"].escape(scope["traj"]) == 0.0
    assert "Box(lower=" in capsys.readouterr().out


def test_readme_gp_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    scope: dict = {}
    exec(compile(blocks[1], "README.md (GP example)", "exec"), scope)
    assert scope["tube"].final.contains_box(scope["tighter"].final)


def test_demo_command(tmp_path):
    r = subprocess.run([sys.executable, "-m", "reachbox", "demo", "--out", str(tmp_path), "--trajectories", "200"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "final box at t = 2.00 s" in r.stdout and "0 outside the tube" in r.stdout
    png = tmp_path / "quadrotor_tube.png"
    assert png.exists() and png.stat().st_size > 20_000

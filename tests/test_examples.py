"""The example scripts run as a user runs them and write what they promise."""

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import requires

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str, cwd: Path) -> str:
    out = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.slow
@requires("cvxpy")
def test_acc_design(tmp_path):
    text = run("acc_design.py", "--paths", "50", "--out", str(tmp_path / "new"), cwd=tmp_path)
    assert (tmp_path / "new" / "acc_design.png").stat().st_size > 0
    assert "PGC gains: [[[0.0, -2.52]], [[-2.61, -1.76]]]" in text
    assert "high misdetection: mean-square stable True" in text


@requires("cvxpy")
@requires("filterpy")
@requires("piqp")
@pytest.mark.slow
def test_kalman_vs_pgc(tmp_path):
    run("kalman_vs_pgc.py", "--paths", "20", "--out", str(tmp_path / "new"), cwd=tmp_path)
    assert (tmp_path / "new" / "kalman_vs_pgc.png").stat().st_size > 0


@pytest.mark.slow
@requires("cvxpy")
def test_robust_from_data(tmp_path):
    text = run("robust_from_data.py", str(tmp_path / "new" / "figure.png"), cwd=tmp_path)
    assert (tmp_path / "new" / "figure.png").stat().st_size > 0
    assert (tmp_path / "new" / "figure.csv").stat().st_size > 0
    assert "robust:" in text and "stable everywhere" in text

"""`lhtwin paper`: the contract of paper_table.json, and the ideal run's accuracy (every
error source off: only the board's timer quantisation is left)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOFS_MM, DOFS_DEG = ("X", "Y", "Z"), ("alpha", "beta", "gamma")


def paper(tmp_path, *args):
    r = subprocess.run([sys.executable, "-m", "lhtwin.cli", "paper", "--out", str(tmp_path),
                        *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads((tmp_path / "paper_table.json").read_text()), r.stdout


@pytest.mark.parametrize("solver", ["lm", "nelder-mead"])
def test_ideal_recovers_every_pose(tmp_path, solver):
    table, out = paper(tmp_path, "--ideal", "--measurements", "20", "--solver", solver)
    assert set(table) == {"a", "b", "c"}
    for pose, row in table.items():
        for dof in DOFS_MM:
            assert row[dof]["mae_mm"] < 0.1, (pose, dof, row[dof])
        for dof in DOFS_DEG:
            assert row[dof]["mae_deg"] < 0.01, (pose, dof, row[dof])
    assert "TABLE I" in out and "TABLE II" in out


def test_default_run_table_form(tmp_path):
    table, out = paper(tmp_path, "--measurements", "30", "--seed", "2")
    for pose, row in table.items():
        for dof in DOFS_MM:
            assert {"mae_mm", "std_mm", "rmse_over_crlb", "std_over_crlb"} <= set(row[dof])
        for dof in DOFS_DEG:
            assert {"mae_deg", "std_deg", "rmse_over_crlb", "std_over_crlb"} <= set(row[dof])
        assert row["nees_mean"] > 0
        # the precision is the angle noise's: tenths of a millimetre, not the bias's
        assert all(row[d]["std_mm"] < 1.0 for d in DOFS_MM)
    assert "18.9" in out  # the paper's own values printed beside

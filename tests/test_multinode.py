"""The multi-node experiment (experiments/multinode.py, the paper's V.B) end to end on a short
run: twin -> capture -> C decoder -> MAP for all five nodes; and its figures."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "humanoid_2stations.toml"
NODES = {"chest", "thigh_r", "shank_r", "thigh_l", "shank_l"}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    pytest.importorskip("lighthouse.firmware")
    from experiments.multinode import run_multinode
    out = tmp_path_factory.mktemp("multinode")
    return run_multinode(SCENE, out, measurements=5, seed=0, solver="lm"), out


def test_rest_all_five_nodes_determined_within_bounds(result):
    res, out = result
    assert (out / "multinode.json").is_file()
    rest = res["motions"]["rest"]
    assert set(rest["nodes"]) == NODES
    for n, d in rest["nodes"].items():
        assert d["measurements"] == 5 and d["ok"] == 5, (n, d["statuses"])
        # measured (seed 0, default error sources: the believed stations are ~1.5 cm /
        # 0.4 deg off): 10-33 mm mean position error, 1.3-1.8 deg rotation error
        assert d["position_error_mm"]["mean_norm"] < 50.0, n
        assert d["rotation_error"]["angle"]["mae_deg"] < 4.0, n
        for dof in ("X", "Y", "Z"):
            assert d["stats"][dof]["std_mm"] < 2.0, (n, dof)   # measured 0.1-0.3 mm


def test_right_leg_raise_standing_side_and_raised_leg(result):
    res, _ = result
    raise_ = res["motions"]["right_leg_raise"]
    for n in ("chest", "thigh_r", "shank_r"):
        d = raise_["nodes"][n]
        assert d["ok"] == 5, (n, d["statuses"])
        assert d["position_error_mm"]["mean_norm"] < 50.0, n
        assert d["rotation_error"]["angle"]["mae_deg"] < 4.0, n
    # the left thigh is hidden behind the raised right leg from one station: only 6 angles,
    # which leave several plausible minima (status "ambiguous", measured 30/30)
    assert raise_["nodes"]["thigh_l"]["ok"] <= 5


def test_figures(result):
    from visualisation.figures import multinode_figures
    res, out = result
    paths = multinode_figures(res, out)
    assert [p.name for p in paths] == ["multinode_rest.png", "multinode_right_leg_raise.png"]
    for p in paths:
        assert p.stat().st_size > 20000

"""Station calibration: the estimator corrects with the OOTX-decoded values (station file's
otherwise) and that removes the calibration's error (experiments/calibration.py)."""
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments.calibration import run_calibration  # noqa: E402
from estimator.nodes import stations_with_ootx  # noqa: E402
from experiments.paper import scene_noise  # noqa: E402
from lighthouse.config import load_scene  # noqa: E402
from lighthouse.geometry import Calibration  # noqa: E402
from evaluation.score import DOFS  # noqa: E402

SCENE = load_scene(ROOT / "scenes" / "jig.toml")


def test_stations_with_ootx_prefers_the_decoded_values():
    st = SCENE.stations
    o = {f: [0.01, 0.02] for f in Calibration.FIELDS}
    out, used = stations_with_ootx(st, {st[0].index: o, st[1].index: None})
    assert used == {st[0].name: "ootx", st[1].name: "station file"}
    np.testing.assert_array_equal(out[0].calibration.phase, [0.01, 0.02])
    np.testing.assert_array_equal(out[1].calibration.phase, st[1].calibration.phase)
    assert st[0].calibration.phase[0] != 0.01          # the input is not modified


def test_scene_noise_modes():
    only = scene_noise(SCENE, False, True).noise
    assert only.sweep_angle_sigma_rad == SCENE.noise.sweep_angle_sigma_rad
    assert not only.calibration
    assert only.station_position_sigma_m == only.jig_position_sigma_m == 0
    assert only.photodiode_position_sigma_m == only.station_orientation_sigma_deg == 0
    cal = scene_noise(SCENE, False, True, calibration_errors=True).noise
    assert cal.calibration and cal.station_position_sigma_m == 0


@pytest.fixture(scope="module")
def calibration_run(tmp_path_factory):
    # 200 measurements: the OOTX frames take ~3.5 s (the run is ~7 s) to arrive
    out = tmp_path_factory.mktemp("cal")
    res = run_calibration(ROOT / "scenes" / "jig.toml", measurements=200, out_dir=out, quiet=True)
    res["out"] = out
    return res


def test_correction_removes_the_calibration_error(calibration_run):
    off, on = calibration_run["tables"]["correction_off"], calibration_run["tables"]["correction_on"]
    for pose in on:
        for dof in ("X", "Y", "Z"):
            assert off[pose][dof]["mae_mm"] > 20 * on[pose][dof]["mae_mm"], (pose, dof)
            assert on[pose][dof]["mae_mm"] < 0.3
        # with the correction the remaining error is the angle noise's: at the bound
        for dof in DOFS:
            assert on[pose][dof]["rmse_over_crlb"] < 1.3
        assert 4 < on[pose]["nees_mean"] < 8.5
        assert off[pose]["nees_mean"] > 1000


def test_the_decoded_ootx_was_used(calibration_run):
    import json
    # paper_details.json of the corrected run says where the calibration came from
    d = json.loads((calibration_run["out"] / "correction_on" / "paper_details.json").read_text())
    assert d["calibration_correction"] and "ootx" in d["calibration"]
    for pose in d["poses"].values():
        assert set(pose["calibration_source"].values()) == {"ootx"}
    off = json.loads((calibration_run["out"] / "correction_off" / "paper_details.json").read_text())
    assert not off["calibration_correction"]

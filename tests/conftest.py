"""Shared fixtures: data several test files estimate from."""
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


@pytest.fixture(scope="session")
def gait_2s():
    """(groups, rig, stations, angle noise) of 2 s of the two-station humanoid's gait through the
    firmware decoder, stations with their decoded OOTX: what the compiled kernels' end-to-end
    equality tests estimate."""
    from estimator.nodes import stations_with_ootx
    from experiments.common import capture_and_decode
    from experiments.multinode import with_motion
    from lighthouse import config
    from lighthouse.pipeline import group_measurements

    path = ROOT / "scenes" / "humanoid_2stations.toml"
    scene = with_motion(config.load_scene(path), path.parent / "motions" / "gait_in_place.toml")
    with tempfile.TemporaryDirectory() as d:
        cap, dec, _, _, _ = capture_and_decode(scene, 2.0, 0, d, "gait")
    stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    return (group_measurements(dec.angles, cap.rig, stations), cap.rig, stations,
            scene.noise.sweep_angle_sigma_rad)

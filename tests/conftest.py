"""Shared fixtures: data several test files estimate from."""
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
REAL_HMD = ROOT.parent / "shared" / "data" / "libsurvive-lh1"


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


@pytest.fixture(scope="session")
def real_headset(tmp_path_factory):
    """(rig, stations, groups, seconds, angle table) of the real HTC headset of
    ../shared/data/libsurvive-lh1 imported as `lhtwin bench estimate` does
    (experiments.bench_estimate.headset); the test is skipped where the capture is absent."""
    if not (REAL_HMD / "hmd.rec.gz").exists():
        pytest.skip("real capture not available")
    from experiments.bench_estimate import headset
    return headset(tmp_path_factory.mktemp("real_headset"), REAL_HMD)


def compiled_and_reference(dispatch, reference, model, angles):
    """A compiled kernel's dispatcher (estimator.initial's p3p_starts, triangulation_starts)
    run as the estimator runs it and with lm.using("numpy"), after checking that the numpy
    switch runs the reference itself (the same arrays to the bit): (compiled, reference)."""
    from estimator import lm
    got = dispatch(model, angles)
    with lm.using("numpy"):
        ref = dispatch(model, angles)
    for x, y in zip(ref, reference(model, angles)):
        np.testing.assert_array_equal(x, y)
    return got, ref

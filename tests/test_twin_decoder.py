"""The twin's stream through the firmware's C decoder (lighthouse.firmware): OOTX and angles."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import twin
from lighthouse.config import Noise, load_scene
from lighthouse.geometry import ROTOR_PERIOD_S
from twin import ootx

fw = pytest.importorskip("lighthouse.firmware")

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"
TICK_RAD = 2 * np.pi / ROTOR_PERIOD_S / twin.board().tick_hz   # one tick of sweep angle


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


def decode(res):
    dec = fw.Decoder(tick_hz=res.tick_hz, counter_bits=res.counter_bits,
                     n_channels=res.rig_true.n_channels, n_stations=len(res.stations_true))
    frames = dec.feed(res.pulses) + dec.flush()
    return dec, frames


def expected_by_channel(res):
    exp = twin.expected_angles(res.stations_true, res.rig_true, res.node_truth.positions[0],
                               res.node_truth.quats[0])            # (S, P, 2)
    ch = np.concatenate([n.channels for n in res.rig_true.nodes])
    out = np.full((res.rig_true.n_channels,) + exp.shape[:1] + (2,), np.nan)
    out[ch] = exp.transpose(1, 0, 2)
    return out


def test_ootx_round_trip_through_the_c_decoder(scene):
    # calibration on, everything else ideal: the stations send their configured payloads
    sc = dataclasses.replace(scene, noise=dataclasses.replace(Noise.ideal(), calibration=True))
    res = twin.simulate(sc, 7.0, seed=1)
    dec, _ = decode(res)
    got = dec.ootx
    for st in res.stations_true:
        info = got[st.index]
        assert info is not None, f"no OOTX frame from station {st.index}"
        assert info["payload"] == ootx.payload_v6(st.ootx, st.calibration)
        assert info["id"] == st.ootx["id"] and info["mode"] == st.ootx["mode"]
        for k in ("phase", "tilt", "curve", "gibphase", "gibmag"):
            np.testing.assert_allclose(info[k], getattr(st.calibration, k), rtol=1e-3, atol=1e-6)
        c = dec.ootx_counters(st.index)
        assert c["frames_ok"] >= 1 and c["crc_errors"] == 0 and c["framing_errors"] == 0


def test_ideal_angles_through_the_c_decoder(scene):
    """Bound 1 tick of angle (4.5 urad at 84 MHz): the flash's edge and the sweep's two edges
    are each quantised by floor, so the centre, (rise + fall) / 2 kept to the half tick, is off
    by (-1, 0] tick and so is the flash: their difference by less than one tick."""
    res = twin.simulate(scene, 1.0, ideal=True, jig_pose="b")
    dec, frames = decode(res)
    assert dec.stats["ootx_crc_errors"] == 0 and dec.stats["lock_losses"] == 0
    err = frames.angle - expected_by_channel(res)[None]
    assert frames.valid.sum() > 0.9 * 3 * 2 * 2 * 30
    assert np.nanmax(np.abs(err)) < 1.0 * TICK_RAD


def test_noisy_angles_through_the_c_decoder(scene):
    res = twin.simulate(scene, 2.0, seed=3)
    _, frames = decode(res)
    err = frames.angle - expected_by_channel(res)[None]
    sigma = scene.noise.sweep_angle_sigma_rad
    assert 0.8 * sigma < np.nanstd(err) < 1.25 * sigma


def test_faulty_stream_still_decodes(scene):
    f = twin.Faults(counter_start=(1 << 32) - 42_000_000, reflection_p=0.05, noise_rate_hz=200,
                    ambient_rate_hz=2, sync_drop_p=0.1, shuffle_window=3)
    res = twin.simulate(scene, 2.0, seed=5, faults=f)
    dec, frames = decode(res)
    s = dec.stats
    assert s["noise"] > 0 and s["locks"] >= 1
    good = np.isfinite(frames.angle)
    err = frames.angle - expected_by_channel(res)[None]
    assert good.sum() > 0.7 * 3 * 2 * 2 * 60
    assert np.nanmedian(np.abs(err)) < 5 * scene.noise.sweep_angle_sigma_rad

"""The receiver's own crystal (config.Noise.receiver_clock_ppm): the twin's board timer runs
off the stations' time base, the decoder sees it, measures it, and (once the firmware's
correction is in) corrects it (experiments/clock.py)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import twin
from experiments.clock import angle_errors, correction_available, run_clock
from lighthouse import config
from lighthouse import firmware as fw
from lighthouse.errors import InputError
from lighthouse.pipeline import frames_clock_ppm

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "jig.toml"


def test_default_and_ideal():
    assert config.Noise().receiver_clock_ppm == 20.0
    assert config.Noise.ideal().receiver_clock_ppm == 0.0


def test_scene_may_set_a_slow_crystal(tmp_path):
    text = SCENE.read_text()
    p = tmp_path / "s.toml"
    base = SCENE.parent
    text = text.replace('"jig.xml"', f'"{base / "jig.xml"}"').replace(
        '"rigs/', f'"{base}/rigs/').replace('"stations/', f'"{base}/stations/')
    p.write_text(text + "\n[noise]\nreceiver_clock_ppm = -35.0\n" if "[noise]" not in text
                 else text.replace("[noise]", "[noise]\nreceiver_clock_ppm = -35.0"))
    assert config.load_scene(p).noise.receiver_clock_ppm == -35.0


def _decode(ppm, **kw):
    scene = config.load_scene(SCENE)
    sc = dataclasses.replace(scene, noise=dataclasses.replace(config.Noise.ideal(),
                                                              receiver_clock_ppm=ppm))
    res = twin.simulate(sc, 0.5, seed=2, jig_pose="b")
    dec = fw.Decoder(tick_hz=res.tick_hz, counter_bits=res.counter_bits,
                     n_channels=res.rig_true.n_channels, n_stations=len(res.stations_true), **kw)
    return res, dec.feed(res.pulses) + dec.flush()


def test_the_decoder_sees_the_crystal_and_its_rate_is_measured():
    tick = 2 * np.pi / (1 / 60) / twin.board().tick_hz
    res0, f0 = _decode(0.0)
    res50, f50 = _decode(50.0)
    e0, e50 = np.abs(angle_errors(res0, f0)), np.abs(angle_errors(res50, f50))
    assert e0.max() < tick
    # 50 ppm of an angle's flash-to-hit time (a quarter to three quarters of a slot): tens of
    # ticks, as measured (18.0 ticks max on pose b, 18.8 on pose a)
    assert np.median(e50) > 10 * tick
    assert frames_clock_ppm(f50, res50.tick_hz, res50.counter_bits) == pytest.approx(50, abs=0.5)
    assert frames_clock_ppm(f0, res0.tick_hz, res0.counter_bits) == pytest.approx(0, abs=0.5)


@pytest.mark.skipif(not correction_available(),
                    reason="the decoder's clock correction (branch fw-oracle) is not merged yet")
def test_correction_brings_50_ppm_back_within_one_tick():
    tick = 2 * np.pi / (1 / 60) / twin.board().tick_hz
    res, frames = _decode(50.0, clock_correction=True)
    assert np.abs(angle_errors(res, frames)).max() < tick


def test_clock_table_runs(tmp_path):
    r = run_clock(SCENE, ppms=(0.0, 50.0), seconds=0.5, out_dir=tmp_path, quiet=True)
    assert (tmp_path / "clock.json").is_file()
    rows = {row["ppm"]: row for row in r["rows"] if row["correction"] is not True}
    assert rows[50.0]["max_abs_error_urad"] > 10 * rows[0.0]["max_abs_error_urad"]

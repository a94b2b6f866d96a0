"""The receiver's own crystal (config.Noise.receiver_clock_ppm): the twin's board timer runs
off the stations' time base, the decoder sees it, measures it and corrects its angles by it
(experiments/clock.py; the C side: firmware/tests/host/test_rate.c)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import twin
from experiments.clock import angle_errors, correction_available, run_clock
from lighthouse import config
from lighthouse import firmware as fw
from lighthouse.errors import InputError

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


def _decode(ppm, seconds=0.5, **kw):
    scene = config.load_scene(SCENE)
    sc = dataclasses.replace(scene, noise=dataclasses.replace(config.Noise.ideal(),
                                                              receiver_clock_ppm=ppm))
    res = twin.simulate(sc, seconds, seed=2, jig_pose="b")
    dec = fw.Decoder(tick_hz=res.tick_hz, counter_bits=res.counter_bits,
                     n_channels=res.rig_true.n_channels, n_stations=len(res.stations_true), **kw)
    return res, dec.feed(res.pulses) + dec.flush(), dec


def test_the_decoder_sees_the_crystal_and_its_rate_is_measured():
    tick = 2 * np.pi / (1 / 60) / twin.board().tick_hz
    res0, f0, d0 = _decode(0.0, rate_correction=False)
    res50, f50, d50 = _decode(50.0, rate_correction=False)
    e0, e50 = np.abs(angle_errors(res0, f0)), np.abs(angle_errors(res50, f50))
    assert e0.max() < tick
    # 50 ppm of an angle's flash-to-hit time (a quarter to three quarters of a slot): tens of
    # ticks, as measured (18.0 ticks max on pose b, 18.8 on pose a)
    assert np.median(e50) > 10 * tick
    assert d50.rate_ppm == pytest.approx(50, abs=0.5)
    assert d0.rate_ppm == pytest.approx(0, abs=0.5)


def test_correction_brings_50_ppm_back_within_one_tick():
    assert correction_available()
    tick = 2 * np.pi / (1 / 60) / twin.board().tick_hz
    res, frames, dec = _decode(50.0, seconds=1.5, rate_correction=True)
    # once the rate estimate has settled (DECODER.md: by frame 9; scored from 1 s on): within
    # one tick of the twin's exact angles, as at 0 ppm (measured: 0.74 tick max on pose a
    # against 18.8 uncorrected); before it, the nominal period's error
    settled = np.abs(angle_errors(res, frames, after_s=1.0))
    assert settled.size > 100 and settled.max() < tick
    assert np.abs(angle_errors(res, frames)).max() > 10 * tick
    assert dec.rate_ppm == pytest.approx(50, abs=0.5)


def test_clock_table_runs(tmp_path):
    r = run_clock(SCENE, ppms=(0.0, 50.0), seconds=1.3, out_dir=tmp_path, quiet=True)
    assert (tmp_path / "clock.json").is_file()
    off = {row["ppm"]: row for row in r["rows"] if row["correction"] is False}
    on = {row["ppm"]: row for row in r["rows"] if row["correction"] is True}
    assert off[50.0]["max_abs_error_urad"] > 10 * off[0.0]["max_abs_error_urad"]
    assert on[50.0]["settled_max_abs_error_ticks"] < 1.0

"""The decoder's receiver clock-rate measurement and correction (firmware/src/lh_lock.c,
DECODER.md "Clock rate") through the binding: the real capture's rate, and what the
correction does to its angles.  The scaled-clock table is the C test
firmware/tests/host/test_rate.c (host preset)."""
import math
from pathlib import Path

import numpy as np
import pytest

from lighthouse import firmware as fw

REC = Path(__file__).resolve().parents[2] / "shared" / "data" / "libsurvive-lh1" / "hmd.rec.gz"


def test_rate_unknown_before_lock():
    dec = fw.Decoder(n_channels=3)
    assert math.isnan(dec.rate_ppm)


@pytest.mark.skipif(not REC.exists(), reason=f"{REC} not present")
def test_real_capture_rate():
    from lighthouse.libsurvive import read_recording
    rec = read_recording(REC, "HMD")
    out = {}
    for corr in (True, False):
        dec = fw.Decoder(tick_hz=48_000_000, counter_bits=32, n_channels=rec.n_channels,
                         rate_correction=corr)
        out[corr] = (dec, dec.feed(rec.pulses) + dec.flush())
    # measured: -6.85 ppm at the end of the capture (-5.8 .. -7.2 after its first second;
    # a least-squares fit of the station flashes over the whole capture: -6.8); the same
    # with the correction off
    assert -9.0 < out[True][0].rate_ppm < -4.0
    assert out[True][0].rate_ppm == out[False][0].rate_ppm
    a, b = out[True][1], out[False][1]
    assert np.array_equal(a.valid, b.valid) and np.array_equal(a.t_hit, b.t_hit)
    m = a.valid & ~a.extrapolated
    d = np.abs(a.angle[m] - b.angle[m])
    # e (angle + pi/2): 6.8e-6 x up to ~2.5 rad, about 2 ticks (7.9e-6 rad each); measured
    # 1.7e-5.  Extrapolated angles also move their reference by n measured slots.
    assert 1e-5 < d.max() < 2e-5
    x = a.valid & a.extrapolated
    assert np.abs(a.angle[x] - b.angle[x]).max() > d.max()

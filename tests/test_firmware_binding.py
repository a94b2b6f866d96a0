"""The ctypes binding of the firmware core: layout checks, a synthetic pulse train."""
import numpy as np
import pytest

from lighthouse import firmware as fw


def test_layout_and_board_info():
    assert fw.PULSE_DTYPE.itemsize == 8
    assert fw.PULSE_DTYPE.names == ("rise", "width", "channel", "flags")
    info = fw.board_info()
    assert info["tick_hz"] == 84_000_000 and info["counter_bits"] == 32
    assert info["max_channels"] == 16 and info["wire_version"] == 1
    assert info["max_payload"] == 1024
    # the host build takes the 4-station what-if (setup.py); boards build with 2
    assert info["LH_MAX_CHANNELS"] >= 16 and info["LH_MAX_STATIONS"] in (2, 4)
    assert info["pulse_record_size"] == 8


def _train(tick_hz, n_slots, angles, counter_bits=32, t0=1000, vis=(True, True)):
    """Mode-B slot pattern; angles[ch][station][axis]."""
    k48 = tick_hz / 48e6
    slot, dt = round(400000 * k48), round(20000 * k48)
    turn = tick_hz / 60
    rows = []
    n_ch = len(angles)
    for i in range(n_slots):
        k = i % 4
        sweeper, axis = k // 2, k % 2
        start = t0 + i * slot
        for s in range(2):
            if not vis[s]:
                continue
            code = ((s != sweeper) << 2) | axis
            w = round((3000 + 500 * code - 20) * k48)
            for c in range(n_ch):
                rows.append((start + s * dt + 7 * c, w - 7 * c, c))
        flash = start + sweeper * dt
        for c in range(n_ch):
            w = 2 * round(125 * k48)
            centre = round(flash + (angles[c][sweeper][axis] + np.pi / 2) / (2 * np.pi) * turn)
            rows.append((centre - w // 2, w, c))   # centre exact: w is even
    rows.sort(key=lambda r: r[0] + r[1])       # falling-edge order
    p = np.zeros(len(rows), fw.PULSE_DTYPE)
    a = np.array(rows, dtype=np.int64)
    p["rise"] = a[:, 0] & ((1 << counter_bits) - 1)
    p["width"] = a[:, 1]
    p["channel"] = a[:, 2]
    return p


ANG = [[[-0.5 + 0.1 * c, -0.2], [0.3, 0.1 * c]] for c in range(3)]


@pytest.mark.parametrize("tick_hz,bits", [(84_000_000, 32), (48_000_000, 32), (24_000_000, 24)])
def test_decoder_angles(tick_hz, bits):
    p = _train(tick_hz, 40, ANG, counter_bits=bits, t0=(1 << bits) - 3_000_000)
    dec = fw.Decoder(tick_hz=tick_hz, counter_bits=bits, n_channels=3)
    fr = dec.feed(p)
    fr = fr + dec.flush()
    assert fr.valid.shape[1:] == (3, 2, 2)
    assert fr.angle.dtype == np.float32 and fr.t_hit.dtype == np.uint32
    want = np.broadcast_to(np.array(ANG, np.float64), fr.angle.shape)
    tol = 0.5 * 2 * np.pi * 60 / tick_hz + 1e-6
    assert np.all(np.abs(fr.angle[fr.valid] - want[fr.valid]) <= tol)
    assert fr.valid.sum() == 3 * 39            # first slot lost to the lock (bound: 2 slots)
    assert np.all(np.isnan(fr.angle[~fr.valid]))
    st = dec.stats
    assert set(st) == set(fw.STATS_FIELDS)
    assert st["angles_out"] == 3 * 39 and st["locks"] == 1 and st["lock_losses"] == 0
    drops = sum(st[k] for k in ("bad_channel", "late", "noise", "ambient", "sync_copies",
                                "sweeps_unlocked", "sweeps_no_station", "sweeps_outside",
                                "sweeps_ambiguous", "sweeps_width"))
    assert drops + st["angles_out"] == st["pulses_in"] == len(p)
    assert dec.ootx == {0: None, 1: None}


def test_feed_in_chunks_equals_one_batch():
    p = _train(84_000_000, 30, ANG)
    a = fw.Decoder(n_channels=3)
    fa = a.feed(p) + a.flush()
    b = fw.Decoder(n_channels=3)
    fb = fw.Frames.empty(3, 2)
    for i in range(0, len(p), 7):
        fb = fb + b.feed(p[i:i + 7])
    fb = fb + b.flush()
    assert np.array_equal(fa.valid, fb.valid)
    assert np.array_equal(fa.t_hit, fb.t_hit)
    assert np.array_equal(fa.cycle, fb.cycle)


def test_bad_channel_and_args():
    p = _train(84_000_000, 8, ANG)
    dec = fw.Decoder(n_channels=2)
    dec.feed(p)
    assert dec.stats["bad_channel"] == int((p["channel"] >= 2).sum())
    with pytest.raises(ValueError):
        fw.Decoder(n_channels=0)
    with pytest.raises(ValueError):
        fw.Decoder(n_stations=fw.board_info()["LH_MAX_STATIONS"] + 1)


def test_angles_payload_round_trip():
    p = _train(84_000_000, 20, ANG)
    dec = fw.Decoder(n_channels=3)
    fr = dec.feed(p) + dec.flush()
    pl = fw.encode_angles_payload(fr, 2)
    back = fw.decode_angles_payload(pl, 3, 2)
    assert np.array_equal(back.valid[0], fr.valid[2])
    assert np.array_equal(back.t_hit[0], fr.t_hit[2])
    np.testing.assert_array_equal(back.angle[0][fr.valid[2]], fr.angle[2][fr.valid[2]])

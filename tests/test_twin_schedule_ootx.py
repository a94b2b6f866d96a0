"""twin: the slot pattern, the sync length code, and OOTX framing."""
from pathlib import Path

import numpy as np
import pytest

from lighthouse.config import load_scene
from lighthouse.geometry import FLASH_SPACING_S, SLOT_S, Calibration
from twin import ootx, schedule

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"


@pytest.mark.parametrize("S", [1, 2, 3, 4])
def test_slot_pattern(S):
    sc = schedule.make_schedule(S, 0.0, 2 * S * SLOT_S * 3)
    k = np.arange(len(sc)) % (2 * S)
    assert np.array_equal(sc.sweeper, k // 2) and np.array_equal(sc.rotor, k % 2)
    np.testing.assert_allclose(sc.t_start, np.arange(len(sc)) * SLOT_S)
    np.testing.assert_allclose(sc.t_flash - sc.t_start[:, None], np.broadcast_to(np.arange(S) * FLASH_SPACING_S, sc.t_flash.shape), atol=1e-12)
    assert np.isclose(FLASH_SPACING_S, 416.6667e-6, atol=1e-9)
    if S == 1:
        assert not sc.skip.any()                     # V1 mode A: the lone station never skips
        assert np.array_equal(sc.rotor, np.arange(len(sc)) % 2)
    else:
        # exactly the sweeping station's flash says "sweep", every other one "skip"
        assert np.array_equal(~sc.skip, np.arange(S)[None, :] == sc.sweeper[:, None])
    # every flash carries the sweeping rotor's axis bit
    assert np.array_equal(sc.code & 1, np.repeat(sc.rotor[:, None], S, axis=1))


def test_schedule_window_and_start_offset():
    sc = schedule.make_schedule(2, 10 * SLOT_S + 1e-4, 4 * SLOT_S)
    assert sc.slot[0] == 11 and len(sc) == 4            # slots starting inside the window
    assert np.array_equal(sc.sweeper, [1, 0, 0, 1]) and np.array_equal(sc.rotor, [1, 0, 1, 0])


def test_sync_nominal_lengths():
    # 62.5 us + 10.4 us axis + 20.8 us data + 41.7 us skip
    for axis in (0, 1):
        for data in (0, 1):
            for skip in (0, 1):
                c = schedule.sync_code(axis, data, skip)
                assert c == axis + 2 * data + 4 * skip
                want = 62.5e-6 + 10.4167e-6 * axis + 20.8333e-6 * data + 41.6667e-6 * skip
                assert abs(schedule.sync_nominal_s(c) - want) < 1e-9
                assert np.isclose(schedule.sync_nominal_s(c) * 48e6, 3000 + 500 * c)


def test_ootx_bits_on_the_flashes():
    sc = schedule.make_schedule(2, 5 * SLOT_S, 40 * SLOT_S,
                                [np.array([1, 0, 0, 1, 1]), np.array([0, 1])])
    assert np.array_equal(sc.data[:, 0], np.array([1, 0, 0, 1, 1])[sc.slot % 5])
    assert np.array_equal(sc.data[:, 1], np.array([0, 1])[sc.slot % 2])
    assert np.array_equal((sc.code >> 1) & 1, sc.data)


# ---------------------------------------------------------------- OOTX
def _station():
    return load_scene(SCENE).stations[1]


def test_payload_v6_layout():
    st = _station()
    p = ootx.payload_v6(st.ootx, st.calibration)
    assert len(p) == 33
    f = ootx.parse_v6(p)
    assert f["id"] == 0xF77E21F3 and f["mode"] == 1 and f["fw_version"] == st.ootx["fw_version"]
    assert f["accel_dir"] == st.ootx["accel_dir"] and f["hw_version"] == st.ootx["hw_version"]
    for k in Calibration.FIELDS:  # binary16: ~3 significant digits
        np.testing.assert_allclose(f[k], getattr(st.calibration, k), rtol=1e-3, atol=1e-6)
    # byte offsets: id right after fw version, little-endian
    assert p[2:6] == (0xF77E21F3).to_bytes(4, "little")


def test_frame_bits_structure():
    st = _station()
    payload = ootx.payload_v6(st.ootx, st.calibration)
    bits = ootx.frame_bits(payload)
    assert len(bits) == 18 + 17 * (2 + 34 + 4) // 2
    assert not bits[:17].any() and bits[17] == 1
    words = bits[18:].reshape(-1, 17)
    assert words[:, 16].all()                                   # stuffing bits
    first = int("".join(map(str, words[0, :16])), 2)
    assert first == (33 << 8)           # length 33 LE: the earlier byte (33) is the high byte
    # no 17 zeros in a row after the preamble, so the preamble is unambiguous
    run, longest = 0, 0
    for b in bits[18:]:
        run = run + 1 if b == 0 else 0
        longest = max(longest, run)
    assert longest < 17
    assert ootx.decode_bits(np.tile(bits, 3)) == [payload] * 3


def test_reference_decoder_rejects_a_flipped_bit():
    st = _station()
    payload = ootx.payload_v6(st.ootx, st.calibration)
    bits = ootx.frame_bits(payload).copy()
    bits[18 + 17 * 5 + 3] ^= 1                                   # a payload bit
    assert ootx.decode_bits(bits) == []

"""Wire frames through the C encoder and the C streaming reader."""
import random

import pytest

from lighthouse import firmware as fw


def test_constants_and_vectors():
    assert fw.FRAME_PULSES == 1 and fw.FRAME_ANGLES == 2 and fw.FRAME_STATUS == 3
    assert fw.FRAME_OOTX == 4 and fw.FRAME_META == 0x10
    assert fw.crc32(b"123456789") == 0xCBF43926
    assert fw.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert fw.cobs_decode(b"\x03\x11\x22\x02\x33") == b"\x11\x22\x00\x33"
    assert fw.cobs_decode(b"\x05\x11") is None


def test_frame_layout():
    f = fw.encode_frame(fw.FRAME_META, 0x1234, b"{}")
    assert f[0] == 0 and f[-1] == 0 and 0 not in f[1:-1]   # delimited on both sides
    body = fw.cobs_decode(f[1:-1])
    assert body[:6] == bytes([1, 0x10, 0x34, 0x12, 2, 0])
    assert body[6:8] == b"{}"
    assert int.from_bytes(body[8:], "little") == fw.crc32(body[:8])
    with pytest.raises(ValueError):
        fw.encode_frame(1, 0, bytes(1025))


def _stream(n=300, seed=1):
    rnd = random.Random(seed)
    frames = []
    for k in range(n):
        payload = bytes(rnd.randrange(256) for _ in range(rnd.choice([0, 1, 8, 100, 300, 1024])))
        frames.append((rnd.choice([1, 2, 3, 4, 16]), (65000 + k) & 0xFFFF, payload))
    return frames


def test_clean_stream_any_chunking():
    frames = _stream()
    data = b"".join(fw.encode_frame(*f) for f in frames)
    rnd = random.Random(3)
    r = fw.FrameReader()
    out, i = [], 0
    while i < len(data):
        n = rnd.randrange(1, 700)
        out += r.feed(data[i:i + n])
        i += n
    assert out == frames
    assert r.stats == {"frames_ok": len(frames), "crc_errors": 0, "framing_errors": 0,
                       "oversize": 0, "lost": 0, "bytes_discarded": 0}


def test_damaged_stream_recovers_every_intact_frame():
    frames = _stream(400, seed=2)
    enc = [bytearray(fw.encode_frame(*f)) for f in frames]
    rnd = random.Random(5)
    damaged = set()
    for k in rnd.sample(range(1, 399), 60):
        kind = k % 3
        e = enc[k]
        if kind == 0:                        # bit flip in the body (never a delimiter)
            i = rnd.randrange(1, len(e) - 1)
            e[i] ^= 1 << rnd.randrange(8)
            if e[i] == 0:
                e[i] = 0x5A
        elif kind == 1:                      # truncated: the rest of the frame never came
            cut = rnd.randrange(2, len(e) - 1)
            enc[k] = e[:cut] + b"\x00"
        else:                                # garbage inserted inside
            i = rnd.randrange(1, len(e) - 1)
            enc[k] = e[:i] + bytes(rnd.randrange(1, 256) for _ in range(5)) + e[i:]
        damaged.add(k)
    garbage = b"\x00\x13\x37\x00\x00"        # noise between frames, delimited
    data = garbage + b"".join(bytes(e) for e in enc) + garbage
    r = fw.FrameReader()
    out = []
    for i in range(0, len(data), 97):
        out += r.feed(data[i:i + 97])
    intact = [f for k, f in enumerate(frames) if k not in damaged]
    # every intact frame comes out, in order; no damaged frame slips through
    assert [f for f in out if f in intact] == intact
    assert all(f in intact for f in out)
    st = r.stats
    assert st["frames_ok"] == len(out) == len(intact)
    assert st["lost"] == len(damaged)
    assert st["crc_errors"] + st["framing_errors"] >= len(damaged) - 5
    assert st["bytes_discarded"] > 0


def test_oversize():
    r = fw.FrameReader()
    out = r.feed(b"\x01" * 5000 + b"\x00" + fw.encode_frame(2, 7, b"abc"))
    assert out == [(2, 7, b"abc")]
    assert r.stats["oversize"] == 1

"""OOTX: a base station's payload as the bit stream its sync flashes carry, one bit a flash.

Payload, protocol version 6 (lighthouse-v1.md "OOTX"), little-endian, halves as IEEE binary16:
fw version u16, id u32, phase[2], tilt[2], unlock count u8, hw version u8, curve[2],
accel dir s8 x3, gibphase[2], gibmag[2], mode u8, faults u8 (33 bytes).
Frame: 17 zeros, a one, then the byte stream [length u16 LE][payload padded to even]
[zlib crc32 of the payload u32 LE] as 16-bit words, the earlier byte the high one, each word
sent most significant bit first and followed by a stuffing bit 1 (firmware/include/lh_ootx.h).
"""
from __future__ import annotations

import struct
import zlib

import numpy as np

from lighthouse.geometry import Calibration

PREAMBLE_ZEROS = 17
V6_SIZE = 33


def _halves(values) -> bytes:
    return np.asarray(values, dtype=np.float64).astype("<f2").tobytes()


def payload_v6(ootx: dict, cal: Calibration) -> bytes:
    """The 33-byte v6 payload from a station's OOTX fields (config.OOTX_DEFAULTS keys) and
    calibration (radians, index [0] horizontal rotor)."""
    accel = [int(v) for v in ootx.get("accel_dir", (0, 0, 127))]
    if any(not -128 <= v <= 127 for v in accel):
        raise ValueError(f"accel_dir must be s8, got {accel}")
    out = (struct.pack("<HI", int(ootx.get("fw_version", 0x0436)) & 0xFFFF,
                       int(ootx.get("id", 0)) & 0xFFFFFFFF)
           + _halves(cal.phase) + _halves(cal.tilt)
           + struct.pack("<BB", int(ootx.get("unlock_count", 0)) & 0xFF,
                         int(ootx.get("hw_version", 9)) & 0xFF)
           + _halves(cal.curve) + struct.pack("<3b", *accel)
           + _halves(cal.gibphase) + _halves(cal.gibmag)
           + struct.pack("<BB", int(ootx.get("mode", 0)) & 0xFF, int(ootx.get("faults", 0)) & 0xFF))
    assert len(out) == V6_SIZE
    return out


def parse_v6(payload: bytes) -> dict:
    """Inverse of payload_v6 (for tests and tools): fields as Python values, halves as floats."""
    fw, ident = struct.unpack_from("<HI", payload, 0)
    h = lambda off: np.frombuffer(payload, "<f2", 2, off).astype(float)  # noqa: E731
    unlock, hw = struct.unpack_from("<BB", payload, 14)
    accel = list(struct.unpack_from("<3b", payload, 20))
    mode, faults = struct.unpack_from("<BB", payload, 31)
    return {"fw_version": fw, "id": ident, "phase": h(6), "tilt": h(10), "unlock_count": unlock,
            "hw_version": hw, "curve": h(16), "accel_dir": accel, "gibphase": h(23),
            "gibmag": h(27), "mode": mode, "faults": faults}


def frame_bytes(payload: bytes) -> bytes:
    """[length u16 LE][payload, padded to even][crc32 of the unpadded payload, u32 LE]."""
    padded = payload + b"\x00" * (len(payload) % 2)
    return struct.pack("<H", len(payload)) + padded + struct.pack("<I", zlib.crc32(payload))


def frame_bits(payload: bytes) -> np.ndarray:
    """One whole frame as bits (uint8 0/1), in the order the flashes send them."""
    stream = np.frombuffer(frame_bytes(payload), dtype=np.uint8)
    words = np.unpackbits(stream).reshape(-1, 16)  # MSB first, earlier byte high
    words = np.concatenate([words, np.ones((len(words), 1), np.uint8)], axis=1)  # stuffing
    pre = np.zeros(PREAMBLE_ZEROS + 1, np.uint8)
    pre[-1] = 1
    return np.concatenate([pre, words.ravel()])


def station_bits(ootx: dict, cal: Calibration) -> np.ndarray:
    """The repeating bit stream of one station (the frame, sent again and again)."""
    return frame_bits(payload_v6(ootx, cal))


def decode_bits(bits) -> list[bytes]:
    """A plain reference decoder of the same framing (tests): every payload with a good CRC."""
    bits = np.asarray(bits, dtype=np.uint8)
    out, i, n = [], 0, len(bits)
    while i < n:
        # hunt the preamble: 17 zeros then a one
        zeros = 0
        while i < n and not (zeros >= PREAMBLE_ZEROS and bits[i] == 1):
            zeros = zeros + 1 if bits[i] == 0 else 0
            i += 1
        i += 1
        words = []

        def word():
            nonlocal i
            if i + 17 > n or bits[i + 16] != 1:
                return None
            w = int("".join(map(str, bits[i:i + 16])), 2)
            i += 17
            return w
        w = word()
        if w is None:
            continue
        length = (w >> 8) | ((w & 0xFF) << 8)  # the earlier (low) byte is the word's high byte
        nwords = (length + 1) // 2 + 2
        for _ in range(nwords):
            w = word()
            if w is None:
                break
            words.append(w)
        if len(words) != nwords:
            continue
        raw = b"".join(struct.pack(">H", w) for w in words)
        payload, crc = raw[:length], struct.unpack("<I", raw[-4:])[0]
        if zlib.crc32(payload) == crc:
            out.append(payload)
    return out

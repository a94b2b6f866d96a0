"""Capture files (.lhc): the board's wire bytes, preceded by one META frame.

Writing goes through the firmware's own frame encoder and reading through its frame reader
(lighthouse/firmware.py -> firmware/src), so a capture is byte for byte what a board sends.  A
capture is append-only: a recording cut off mid-write loses only its last, partial frame.
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import firmware as fw
from .config import Rig, Station, parse_rig, parse_stations, stations_to_dict
from .errors import InputError

FORMAT = "lhtwin-capture"
MAX_PAYLOAD = fw.board_info()["max_payload"]
PULSES_PER_FRAME = MAX_PAYLOAD // fw.PULSE_DTYPE.itemsize
STATUS_FIELDS = ("uptime_ticks", "pulses_captured", "ring_overflows", "frames_sent", "output_drops")


def make_meta(source: str, rig: Rig, stations: list[Station], *, tick_hz: int,
              counter_bits: int, t0_ticks: int | None, extra: dict | None = None) -> dict:
    """t0_ticks is the counter value at t = 0 s of the source's clock (the twin's start);
    None for a live recording, whose time then starts at its first pulse."""
    return {"format": FORMAT, "version": 1, "source": source,
            "board": {"tick_hz": int(tick_hz), "counter_bits": int(counter_bits),
                      "channels": int(rig.n_channels)},
            "t0_ticks": None if t0_ticks is None else int(t0_ticks), "rig": rig.to_dict(), **stations_to_dict(stations),
            **(extra or {})}


class FrameWriter:
    """Frames with consecutive sequence numbers, as one sender emits them."""

    def __init__(self, seq: int = 0):
        self.seq = seq

    def frame(self, ftype: int, payload: bytes) -> bytes:
        out = fw.encode_frame(ftype, self.seq & 0xFFFF, payload)
        self.seq += 1
        return out

    def meta(self, meta: dict) -> bytes:
        """META as parts: u16 part index, u16 part count (LE), then a slice of the JSON text."""
        text = json.dumps(meta, separators=(",", ":")).encode("utf-8")
        room = MAX_PAYLOAD - 4
        parts = [text[i:i + room] for i in range(0, len(text), room)] or [b""]
        return b"".join(self.frame(fw.FRAME_META, struct.pack("<HH", k, len(parts)) + part)
                        for k, part in enumerate(parts))

    def pulses(self, pulses: np.ndarray) -> bytes:
        pulses = np.ascontiguousarray(pulses, dtype=fw.PULSE_DTYPE)
        return b"".join(self.frame(fw.FRAME_PULSES, pulses[i:i + PULSES_PER_FRAME].tobytes())
                        for i in range(0, len(pulses), PULSES_PER_FRAME))


def capture_bytes(meta: dict, pulses: np.ndarray) -> bytes:
    w = FrameWriter()
    return w.meta(meta) + w.pulses(pulses)


def write_capture(path, meta: dict, pulses: np.ndarray) -> int:
    data = capture_bytes(meta, pulses)
    Path(path).write_bytes(data)
    return len(data)


@dataclass
class Capture:
    path: str
    meta: dict
    pulses: np.ndarray
    status: list[dict] = field(default_factory=list)
    reader_stats: dict = field(default_factory=dict)
    truncated_bytes: int = 0  # bytes after the last delimiter: a frame cut off mid-write

    @property
    def rig(self) -> Rig:
        return parse_rig(self.meta["rig"], f"{self.path} (META.rig)")

    @property
    def stations(self) -> list[Station]:
        return parse_stations({"stations": self.meta["stations"]}, f"{self.path} (META.stations)")

    @property
    def tick_hz(self) -> int:
        return int(self.meta["board"]["tick_hz"])

    @property
    def counter_bits(self) -> int:
        return int(self.meta["board"]["counter_bits"])


def parse_status(payload: bytes) -> dict:
    """A STATUS frame's lh_board_status_t (WIRE.md): five little-endian u32 counters."""
    vals = np.frombuffer(payload[:4 * len(STATUS_FIELDS)], dtype="<u4")
    return dict(zip(STATUS_FIELDS, (int(v) for v in vals)))


def read_capture(path) -> Capture:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    data = path.read_bytes()
    if not data:
        raise InputError(path, None, "empty capture")
    reader = fw.FrameReader()
    meta, meta_parts, chunks, status = None, [], [], []
    for ftype, _seq, payload in reader.feed(data):
        if ftype == fw.FRAME_META:
            if meta is not None:
                raise InputError(path, "META", "a second META: two captures concatenated?")
            if len(payload) < 4:
                raise InputError(path, "META", "part header missing")
            index, count = struct.unpack_from("<HH", payload)
            if index != len(meta_parts):
                raise InputError(path, "META", f"part {index} of {count} out of order or lost")
            meta_parts.append(payload[4:])
            if len(meta_parts) == count:
                try:
                    meta = json.loads(b"".join(meta_parts).decode("utf-8"))
                except (UnicodeDecodeError, json.JSONDecodeError) as e:
                    raise InputError(path, "META", f"malformed JSON: {e}") from None
        elif ftype == fw.FRAME_PULSES:
            if len(payload) % fw.PULSE_DTYPE.itemsize:
                raise InputError(path, "PULSES", f"payload of {len(payload)} bytes is not a whole "
                                 "number of pulse records")
            chunks.append(np.frombuffer(payload, dtype=fw.PULSE_DTYPE))
        elif ftype == fw.FRAME_STATUS:
            status.append(parse_status(payload))
    tail = len(data) - (data.rfind(b"\x00") + 1)
    if meta is None:
        raise InputError(path, "META", "no META frame: not an lhtwin capture, or its start is lost")
    if meta.get("format") != FORMAT:
        raise InputError(path, "META.format", f"expected {FORMAT!r}, got {meta.get('format')!r}")
    for key in ("board", "rig", "stations"):
        if key not in meta:
            raise InputError(path, f"META.{key}", "missing")
    pulses = np.concatenate(chunks) if chunks else np.zeros(0, dtype=fw.PULSE_DTYPE)
    cap = Capture(str(path), meta, pulses, status, reader.stats, tail)
    cap.rig, cap.stations  # validate now, so that errors name the capture
    return cap

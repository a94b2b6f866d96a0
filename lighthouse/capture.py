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
from . import limits
from .errors import InputError
from .files import atomic_write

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


#: META is written in parts of at most this many JSON bytes: a bit error costs one small
#: part, which any other copy of META replaces (firmware/WIRE.md, "META copies").
META_PART_BYTES = 128
#: A copy of META follows every this many board frames (and ends every capture): ~5% of
#: the bytes, so that a capture damaged anywhere keeps a readable META.
META_EVERY_FRAMES = 32
#: A written capture has at least this many copies between its frames (a short one more
#: often than every META_EVERY_FRAMES): with the first and the last, 5 copies, so a part
#: is lost only if damaged in all 5 (at 1e-4 per bit: 0.11^5 per part).
META_MIN_COPIES = 4
#: Bit 15 of a META part's count: the part header carries the document's CRC-32 (8 bytes).
META_CRC_FLAG = 0x8000


class FrameWriter:
    """Frames with consecutive sequence numbers, as one sender emits them.  META frames,
    written by the host, count in their own sequence (meta_seq), so that copies of META put
    between a board's frames leave the board's sequence numbers, and its gaps, as they were."""

    def __init__(self, seq: int = 0):
        self.seq = seq
        self.meta_seq = 0

    def frame(self, ftype: int, payload: bytes) -> bytes:
        out = fw.encode_frame(ftype, self.seq & 0xFFFF, payload)
        self.seq += 1
        return out

    def meta(self, meta: dict) -> bytes:
        """META as parts: u16 part index, u16 part count | 0x8000, u32 CRC-32 of the whole
        JSON text (LE), then a slice of the text (WIRE.md)."""
        text = json.dumps(meta, separators=(",", ":")).encode("utf-8")
        crc = fw.crc32(text)
        parts = [text[i:i + META_PART_BYTES] for i in range(0, len(text), META_PART_BYTES)] or [b""]
        if len(parts) >= META_CRC_FLAG:
            raise ValueError(f"META of {len(text)} bytes needs more than {META_CRC_FLAG - 1} parts")
        out = []
        for k, part in enumerate(parts):
            out.append(fw.encode_frame(fw.FRAME_META, self.meta_seq & 0xFFFF,
                                       struct.pack("<HHI", k, len(parts) | META_CRC_FLAG, crc) + part))
            self.meta_seq += 1
        return b"".join(out)

    def pulses(self, pulses: np.ndarray, meta: dict | None = None) -> bytes:
        """PULSES frames; with meta, copies of META between them: after every
        META_EVERY_FRAMES frames, and at least META_MIN_COPIES times."""
        pulses = np.ascontiguousarray(pulses, dtype=fw.PULSE_DTYPE)
        n_frames = -(-len(pulses) // PULSES_PER_FRAME)
        every = min(META_EVERY_FRAMES, max(1, -(-n_frames // (META_MIN_COPIES + 1))))
        out = []
        for k, i in enumerate(range(0, len(pulses), PULSES_PER_FRAME)):
            out.append(self.frame(fw.FRAME_PULSES, pulses[i:i + PULSES_PER_FRAME].tobytes()))
            if meta is not None and (k + 1) % every == 0 and k + 1 < n_frames:
                out.append(self.meta(meta))
        return b"".join(out)


def capture_bytes(meta: dict, pulses: np.ndarray) -> bytes:
    """META, the pulse frames with copies of META between them, and a last copy of META."""
    w = FrameWriter()
    return w.meta(meta) + w.pulses(pulses, meta) + w.meta(meta)


def write_capture(path, meta: dict, pulses: np.ndarray) -> int:
    data = capture_bytes(meta, pulses)
    with atomic_write(path, "wb") as f:
        f.write(data)
    return len(data)


class SeqGaps:
    """Gaps in one sender's 16-bit frame counter (WIRE.md): frames lost, repeated, late.

    A step forward of d counts d - 1 lost (modulo 2^16, so a wrap is no gap); the same
    number again, or an older one already seen, is a duplicate (not 65535 lost); an older
    one counted lost before is late (and no longer lost)."""

    WINDOW = 4096

    def __init__(self):
        self.last = None
        self.lost = self.duplicates = self.late = 0
        self._seen: dict[int, None] = {}   # recent sequence numbers, oldest first

    def add(self, seq: int) -> bool:
        """Counts one frame; False if it is a duplicate (to drop)."""
        seq &= 0xFFFF
        if seq in self._seen:
            self.duplicates += 1
            return False
        if self.last is not None:
            d = (seq - self.last) & 0xFFFF
            if d < 0x8000:
                self.lost += d - 1
                self.last = seq
            elif self.lost:
                self.lost -= 1
                self.late += 1
        else:
            self.last = seq
        self._seen[seq] = None
        if len(self._seen) > self.WINDOW:
            del self._seen[next(iter(self._seen))]
        return True

    def stats(self) -> dict:
        return {"lost": self.lost, "duplicates": self.duplicates, "late": self.late}


class MetaParts:
    """Collects META parts from every copy and gives the first document complete and intact.

    Parts with the CRC header (META_CRC_FLAG) from different copies combine, checked by the
    document's CRC-32; a part header without it (captures written before copies) must come
    in order in one run."""

    def __init__(self):
        self.by_doc: dict[tuple, dict[int, bytes]] = {}
        self.bad_parts = 0

    def add(self, payload: bytes) -> None:
        if len(payload) < 4:
            self.bad_parts += 1
            return
        index, count = struct.unpack_from("<HH", payload)
        if count & META_CRC_FLAG:
            if len(payload) < 8:
                self.bad_parts += 1
                return
            crc = struct.unpack_from("<I", payload, 4)[0]
            key, body = (count & ~META_CRC_FLAG, crc), payload[8:]
        else:
            key, body = (count, None), payload[4:]
            if index == 0:
                self.by_doc.pop(key, None)   # a new copy starts: parts in one run
        if index >= key[0]:
            self.bad_parts += 1
            return
        self.by_doc.setdefault(key, {}).setdefault(index, body)

    def documents(self) -> list[bytes]:
        """Every complete document whose CRC (where it has one) checks, in first-seen order."""
        out = []
        for (count, crc), parts in self.by_doc.items():
            if len(parts) != count:
                continue
            text = b"".join(parts[k] for k in range(count))
            if crc is None or fw.crc32(text) == crc:
                out.append(text)
        return out


@dataclass
class Capture:
    path: str
    meta: dict
    pulses: np.ndarray
    status: list[dict] = field(default_factory=list)
    reader_stats: dict = field(default_factory=dict)
    truncated_bytes: int = 0  # bytes after the last delimiter: a frame cut off mid-write
    meta_from: str = "META"   # or "--rig/--stations": every copy of META was damaged
    warnings: list[str] = field(default_factory=list)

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


def parse_status(payload: bytes) -> dict | None:
    """A STATUS frame's lh_board_status_t (WIRE.md): five little-endian u32 counters; None
    for a payload too short to hold them."""
    n = 4 * len(STATUS_FIELDS)
    if len(payload) < n:
        return None
    vals = np.frombuffer(payload[:n], dtype="<u4")
    return dict(zip(STATUS_FIELDS, (int(v) for v in vals)))


def check_meta(meta, path) -> dict:
    """A META document's fields, type- and range-checked (lighthouse/limits.py).

    Raises InputError naming the capture and the META field."""
    if not isinstance(meta, dict):
        raise InputError(path, "META", f"expected a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise InputError(path, "META.format", f"expected {FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("version") != 1:
        raise InputError(path, "META.version", f"expected 1, got {meta.get('version')!r}")
    for key in ("board", "rig", "stations"):
        if key not in meta:
            raise InputError(path, f"META.{key}", "missing")
    board = meta["board"]
    if not isinstance(board, dict):
        raise InputError(path, "META.board", "expected an object")
    err = lambda f, m: InputError(path, f"META.board.{f}", m)  # noqa: E731
    limits.check_board(board.get("tick_hz"), board.get("counter_bits"), err)
    t0 = meta.get("t0_ticks")
    if t0 is not None and (isinstance(t0, bool) or not isinstance(t0, int)
                           or not 0 <= t0 < 2 ** board["counter_bits"]):
        raise InputError(path, "META.t0_ticks", f"expected null or a counter value in "
                         f"[0, 2^{board['counter_bits']}), got {t0!r}")
    sigma = meta.get("angle_noise_sigma_rad")
    if sigma is not None and (isinstance(sigma, bool) or not isinstance(sigma, (int, float))
                              or not 0 <= sigma <= limits.ANGLE_SIGMA_MAX_RAD):
        raise InputError(path, "META.angle_noise_sigma_rad", f"expected null or a number in "
                         f"[0, {limits.ANGLE_SIGMA_MAX_RAD:g}] rad, got {sigma!r}")
    if not isinstance(meta["stations"], list):
        raise InputError(path, "META.stations", "expected a list")
    return meta


def read_capture(path, *, rig: Rig | None = None, stations: list[Station] | None = None) -> Capture:
    """A capture's META, pulses and wire statistics.  rig/stations replace META's (and let a
    capture whose every copy of META is damaged still decode, with the board's timer).

    Raises InputError for a missing, empty or foreign file, two captures concatenated, or a
    META without rig/stations that cannot be read."""
    path = Path(path)
    if path.is_dir():
        raise InputError(path, None, "is a folder, not a capture file")
    if not path.is_file():
        raise InputError(path, None, "file not found")
    data = path.read_bytes()
    if not data:
        raise InputError(path, None, "empty capture")
    reader = fw.FrameReader()
    parts, gaps = MetaParts(), SeqGaps()
    chunks, status = [], []
    malformed, data_frames, meta_frames = 0, 0, 0
    for ftype, seq, payload in reader.feed(data):
        if ftype == fw.FRAME_META:
            if seq == 0 and data_frames:
                raise InputError(path, "META", f"a second capture starts after {data_frames} "
                                 "frames (files concatenated?): split them, or record anew")
            meta_frames += 1
            parts.add(payload)
            continue
        data_frames += 1
        if not gaps.add(seq):
            continue   # a frame repeated on the wire: its pulses are already in
        if ftype == fw.FRAME_PULSES:
            if len(payload) % fw.PULSE_DTYPE.itemsize:
                malformed += 1
                continue
            chunks.append(np.frombuffer(payload, dtype=fw.PULSE_DTYPE))
        elif ftype == fw.FRAME_STATUS:
            st = parse_status(payload)
            if st is None:
                malformed += 1
            else:
                status.append(st)
    tail = len(data) - (data.rfind(b"\x00") + 1)
    stats = {**reader.stats, **gaps.stats(), "malformed_frames": malformed,
             "meta_parts_damaged": parts.bad_parts}
    warnings = []
    docs = parts.documents()
    meta = None
    for text in docs:
        try:
            meta = json.loads(text.decode("utf-8"))
            break
        except (UnicodeDecodeError, json.JSONDecodeError):
            continue
    if len({bytes(d) for d in docs}) > 1:
        raise InputError(path, "META", "two different META documents: two captures "
                         "concatenated? split them")
    meta_from = "META"
    if meta is None:
        if rig is None or stations is None:
            what = ("malformed JSON" if docs else "damaged in every copy" if meta_frames
                    else "no META frame: not an lhtwin capture, or its start is lost")
            raise InputError(path, "META", f"{what}; the pulse frames can still be decoded: "
                             "give --rig and --stations (the board's timer is assumed)")
        info = fw.board_info()
        meta = make_meta(f"{path} (META lost)", rig, stations, tick_hz=info["tick_hz"],
                         counter_bits=info["counter_bits"], t0_ticks=None)
        meta_from = "--rig/--stations"
        warnings.append(f"{path}: META: damaged in every copy; decoding with --rig/--stations "
                        f"and the board's timer ({info['tick_hz']} Hz, {info['counter_bits']} bit)")
    else:
        check_meta(meta, path)
        if rig is not None:
            meta["rig"] = rig.to_dict()
        if stations is not None:
            meta.update(stations_to_dict(stations))
    pulses = np.concatenate(chunks) if chunks else np.zeros(0, dtype=fw.PULSE_DTYPE)
    cap = Capture(str(path), meta, pulses, status, stats, tail, meta_from, warnings)
    cap.rig, cap.stations  # validate now, so that errors name the capture
    return cap

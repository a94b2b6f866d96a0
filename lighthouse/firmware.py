"""ctypes binding of the firmware's portable core (firmware/src, built as lighthouse/_lhcore*.so).

The host runs the very C code the boards run: the pulse decoder (pulses -> angle frames,
OOTX) and the wire (frame encoder, streaming frame reader).  Arrays in, arrays out: a batch
of pulses crosses into C in one call, never one pulse at a time.

    dec = Decoder(tick_hz=48_000_000, n_channels=32)
    frames = dec.feed(pulses)          # pulses: numpy array of PULSE_DTYPE
    frames += dec.flush()
    dec.stats, dec.ootx

The struct mirrors below are checked against the C sizeof at load time (lh_sizeof()), so
a layout change in firmware/include that is not mirrored here fails loudly.
"""
from __future__ import annotations

import ctypes as ct
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .native import LibraryMissing, find_library

__all__ = [
    "PULSE_DTYPE", "PULSE_F_WIDTH_SATURATED", "FRAME_PULSES", "FRAME_ANGLES", "FRAME_STATUS",
    "FRAME_OOTX", "FRAME_META", "FRAME_TYPES", "STATS_FIELDS", "READER_STATS_FIELDS",
    "board_info", "Decoder", "Frames", "encode_frame", "FrameReader",
    "encode_angles_payload", "decode_angles_payload", "crc32", "cobs_encode", "cobs_decode",
    "LibraryMissing", "UART_BAUD",
]

# ---- constants of lh_wire.h (checked against the library at load) ----------------------
FRAME_PULSES = 0x01
FRAME_ANGLES = 0x02
FRAME_STATUS = 0x03
FRAME_OOTX = 0x04
FRAME_META = 0x10
FRAME_TYPES = {"PULSES": FRAME_PULSES, "ANGLES": FRAME_ANGLES, "STATUS": FRAME_STATUS,
               "OOTX": FRAME_OOTX, "META": FRAME_META}
PULSE_F_WIDTH_SATURATED = 0x01
#: lh_config_t.flags: sweep centre at whole ticks, as libsurvive (lh_decoder.h)
CFG_CENTRE_FLOOR = 0x01
#: lh_config_t.flags: angles from the nominal rotor period, no receiver clock-rate correction
CFG_NOMINAL_RATE = 0x02

#: One pulse record exactly as on the wire (lh_pulse_t, little-endian, 8 bytes).
PULSE_DTYPE = np.dtype([("rise", "<u4"), ("width", "<u2"), ("channel", "u1"), ("flags", "u1")])

STATS_FIELDS = (
    "pulses_in", "bad_channel", "late", "reorder_overflow", "noise", "ambient", "sync_copies",
    "flashes", "flashes_unplaced", "sweeps_unlocked", "sweeps_no_station", "sweeps_outside",
    "sweeps_ambiguous", "angles_out", "frames_out", "frame_overflow", "locks", "lock_losses",
    "ootx_frames_ok", "ootx_crc_errors", "ootx_framing_errors",
    "sweeps_width", "flashes_bad_code", "ootx_aborted", "angles_extrapolated",
)
#: every pulse ends in exactly one of these: pulses_in is their sum after a flush
#: (DECODER.md, "Counters: every pulse ends in exactly one")
STATS_PARTITION = ("bad_channel", "late", "noise", "ambient", "sync_copies", "sweeps_unlocked",
                   "sweeps_no_station", "sweeps_outside", "sweeps_ambiguous", "sweeps_width",
                   "angles_out")
READER_STATS_FIELDS = ("frames_ok", "crc_errors", "framing_errors", "oversize", "lost",
                       "bytes_discarded")

# lh_sizeof() selectors (lh_decoder.h)
_SZ_PULSE, _SZ_FRAME, _SZ_STATS, _SZ_OOTX_INFO, _SZ_MAXCH, _SZ_MAXST, _SZ_DEC, _SZ_OOTX, \
    _SZ_READER, _SZ_READER_STATS = range(10)
_C_TICK_HZ, _C_COUNTER_BITS, _C_MAX_CHANNELS, _C_WIRE_VERSION, _C_MAX_PAYLOAD, \
    _C_MAX_ENCODED, _C_FRAME_QUEUE, _C_OOTX_MAX, _C_UART_BAUD = range(10, 19)


class _Pulse(ct.Structure):
    _fields_ = [("rise", ct.c_uint32), ("width", ct.c_uint16), ("channel", ct.c_uint8),
                ("flags", ct.c_uint8)]


class _Config(ct.Structure):
    _fields_ = [("tick_hz", ct.c_uint32), ("counter_bits", ct.c_uint8), ("n_channels", ct.c_uint8),
                ("n_stations", ct.c_uint8), ("flags", ct.c_uint8)]


class _Stats(ct.Structure):
    _fields_ = [(n, ct.c_uint32) for n in STATS_FIELDS]


class _ReaderStats(ct.Structure):
    _fields_ = [(n, ct.c_uint32) for n in READER_STATS_FIELDS]


def _find_library() -> Path:
    return find_library(Path(__file__).parent, "_lhcore", "the firmware core library")


def _load():
    lib = ct.CDLL(str(_find_library()))
    lib.lh_sizeof.restype = ct.c_size_t
    lib.lh_sizeof.argtypes = [ct.c_uint]
    sz = lambda k: int(lib.lh_sizeof(k))  # noqa: E731
    max_ch, max_st = sz(_SZ_MAXCH), sz(_SZ_MAXST)
    ootx_max = sz(_C_OOTX_MAX)

    class OotxInfo(ct.Structure):
        _fields_ = [("valid", ct.c_bool), ("fw_version", ct.c_uint16), ("id", ct.c_uint32),
                    ("phase", ct.c_float * 2), ("tilt", ct.c_float * 2),
                    ("unlock_count", ct.c_uint8), ("hw_version", ct.c_uint8),
                    ("curve", ct.c_float * 2), ("accel_dir", ct.c_int8 * 3),
                    ("gibphase", ct.c_float * 2), ("gibmag", ct.c_float * 2),
                    ("mode", ct.c_uint8), ("faults", ct.c_uint8), ("payload_len", ct.c_uint16),
                    ("payload", ct.c_uint8 * ootx_max)]

    class Ootx(ct.Structure):
        _fields_ = [("zeros", ct.c_uint32), ("stage", ct.c_uint8), ("nbits", ct.c_uint8),
                    ("word", ct.c_uint16), ("len", ct.c_uint16), ("pos", ct.c_uint16),
                    ("crc_rx", ct.c_uint32), ("crc_bytes", ct.c_uint8),
                    ("buf", ct.c_uint8 * ootx_max), ("frames_ok", ct.c_uint32),
                    ("crc_errors", ct.c_uint32), ("framing_errors", ct.c_uint32),
                    ("aborted", ct.c_uint32), ("info", OotxInfo)]

    class Reader(ct.Structure):
        _fields_ = [("stats", _ReaderStats), ("have_seq", ct.c_bool), ("skipping", ct.c_bool),
                    ("last_seq", ct.c_uint16), ("n", ct.c_size_t),
                    ("buf", ct.c_uint8 * sz(_C_MAX_ENCODED)), ("type", ct.c_uint8),
                    ("seq", ct.c_uint16), ("payload_len", ct.c_uint16),
                    ("payload", ct.POINTER(ct.c_uint8))]

    frame_dtype = np.dtype([("cycle", "<u4"), ("t_ref", "<u4"), ("valid", "<u2", (max_ch,)),
                            ("angle", "<f4", (max_ch, max_st, 2)),
                            ("t_hit", "<u4", (max_ch, max_st, 2))], align=True)
    checks = {
        "lh_pulse_t": (sz(_SZ_PULSE), PULSE_DTYPE.itemsize, ct.sizeof(_Pulse)),
        "lh_frame_t": (sz(_SZ_FRAME), frame_dtype.itemsize),
        "lh_stats_t": (sz(_SZ_STATS), ct.sizeof(_Stats)),
        "lh_ootx_info_t": (sz(_SZ_OOTX_INFO), ct.sizeof(OotxInfo)),
        "lh_ootx_t": (sz(_SZ_OOTX), ct.sizeof(Ootx)),
        "lh_frame_reader_t": (sz(_SZ_READER), ct.sizeof(Reader)),
        "lh_reader_stats_t": (sz(_SZ_READER_STATS), ct.sizeof(_ReaderStats)),
    }
    for name, sizes in checks.items():
        if len(set(sizes)) != 1:
            raise ImportError(f"{name}: C sizeof and the binding's mirror differ {sizes}: "
                              "rebuild with `pip install -e .` or update lighthouse/firmware.py")
    if sz(_C_WIRE_VERSION) != 1:
        raise ImportError(f"wire version {sz(_C_WIRE_VERSION)} unknown to this binding")

    u8p = ct.POINTER(ct.c_uint8)
    sigs = {
        "lh_decoder_size": (ct.c_size_t, []),
        "lh_decoder_init": (None, [ct.c_void_p, ct.POINTER(_Config)]),
        "lh_decoder_flush": (None, [ct.c_void_p]),
        "lh_decoder_run": (ct.c_size_t, [ct.c_void_p, ct.c_void_p, ct.c_size_t, ct.c_void_p,
                                         ct.c_size_t]),
        "lh_decoder_pop": (ct.c_bool, [ct.c_void_p, ct.c_void_p]),
        "lh_decoder_stats": (ct.POINTER(_Stats), [ct.c_void_p]),
        "lh_decoder_locked": (ct.c_bool, [ct.c_void_p]),
        "lh_decoder_rate_ppm": (ct.c_float, [ct.c_void_p]),
        "lh_decoder_ootx": (ct.POINTER(Ootx), [ct.c_void_p, ct.c_uint]),
        "lh_frame_encode": (ct.c_size_t, [ct.c_uint8, ct.c_uint16, u8p, ct.c_size_t, u8p,
                                          ct.c_size_t]),
        "lh_frame_reader_init": (None, [ct.POINTER(Reader)]),
        "lh_frame_reader_feed": (ct.c_size_t, [ct.POINTER(Reader), u8p, ct.c_size_t,
                                               ct.POINTER(ct.c_bool)]),
        "lh_angles_payload_encode": (ct.c_size_t, [ct.c_void_p, ct.c_uint, ct.c_uint, u8p,
                                                   ct.c_size_t]),
        "lh_angles_payload_decode": (ct.c_bool, [u8p, ct.c_size_t, ct.c_void_p]),
        "lh_crc32": (ct.c_uint32, [ct.c_uint32, ct.c_void_p, ct.c_size_t]),
        "lh_cobs_encode": (ct.c_size_t, [u8p, ct.c_size_t, u8p, ct.c_size_t]),
        "lh_cobs_decode": (ct.c_size_t, [u8p, ct.c_size_t, u8p, ct.c_size_t]),
    }
    for name, (res, args) in sigs.items():
        f = getattr(lib, name)
        f.restype = res
        f.argtypes = args
    info = {
        "tick_hz": sz(_C_TICK_HZ), "counter_bits": sz(_C_COUNTER_BITS),
        "max_channels": sz(_C_MAX_CHANNELS), "wire_version": sz(_C_WIRE_VERSION),
        "max_payload": sz(_C_MAX_PAYLOAD), "max_encoded": sz(_C_MAX_ENCODED),
        "LH_MAX_CHANNELS": max_ch, "LH_MAX_STATIONS": max_st,
        "frame_queue": sz(_C_FRAME_QUEUE), "pulse_record_size": sz(_SZ_PULSE),
        "uart_baud": sz(_C_UART_BAUD),
    }
    return lib, frame_dtype, Ootx, Reader, info


_LIB, FRAME_DTYPE, _Ootx, _Reader, _INFO = _load()


#: the hardware stack's serial rate (LH_UART_BAUD, lh_wire.h): what a host serial reader opens
UART_BAUD = _INFO["uart_baud"]


def _u8(buf) -> ct.POINTER(ct.c_uint8):
    return ct.cast(buf, ct.POINTER(ct.c_uint8))


def board_info() -> dict:
    """Board and build constants as compiled into the library (lh_wire.h, lh_decoder.h)."""
    return dict(_INFO)


# ---- decoder ------------------------------------------------------------------------------
@dataclass
class Frames:
    """Decoded measurement frames (one per cycle).  ch = the decoder's n_channels,
    S = its n_stations; angle/t_hit are only meaningful where valid (angle is NaN elsewhere)."""
    cycle: np.ndarray   # (n,) uint32
    t_ref: np.ndarray   # (n,) uint32, tick of the first slot's station-0 flash position
    valid: np.ndarray   # (n, ch, S, 2) bool
    angle: np.ndarray   # (n, ch, S, 2) float32, radians
    t_hit: np.ndarray   # (n, ch, S, 2) uint32, tick of the sweep pulse centre
    extrapolated: np.ndarray  # (n, ch, S, 2) bool: sweeping flash not seen in that slot,
    #                           its time extrapolated from the station's last flash

    def __len__(self) -> int:
        return int(self.cycle.shape[0])

    def __add__(self, other: "Frames") -> "Frames":
        return Frames(*(np.concatenate([a, b]) for a, b in zip(self.astuple(), other.astuple())))

    def astuple(self):
        return (self.cycle, self.t_ref, self.valid, self.angle, self.t_hit, self.extrapolated)

    @staticmethod
    def empty(n_channels: int, n_stations: int) -> "Frames":
        return Frames(np.zeros(0, np.uint32), np.zeros(0, np.uint32),
                      np.zeros((0, n_channels, n_stations, 2), bool),
                      np.zeros((0, n_channels, n_stations, 2), np.float32),
                      np.zeros((0, n_channels, n_stations, 2), np.uint32),
                      np.zeros((0, n_channels, n_stations, 2), bool))


def _frames_from_raw(raw: np.ndarray, n_channels: int, n_stations: int) -> Frames:
    nbits = np.arange(n_stations * 2, dtype=np.uint16)
    v = raw["valid"][:, :n_channels]
    valid = ((v[:, :, None] >> nbits[None, None, :]) & 1).astype(bool)
    valid = valid.reshape(len(raw), n_channels, n_stations, 2)
    xbits = ((v[:, :, None] >> (nbits[None, None, :] + 8)) & 1).astype(bool)
    extrap = xbits.reshape(len(raw), n_channels, n_stations, 2) & valid
    angle = raw["angle"][:, :n_channels, :n_stations, :].copy()
    angle[~valid] = np.nan
    t_hit = raw["t_hit"][:, :n_channels, :n_stations, :].copy()
    t_hit[~valid] = 0
    return Frames(raw["cycle"].copy(), raw["t_ref"].copy(), valid, angle, t_hit, extrap)


def as_pulses(pulses) -> np.ndarray:
    """Any array-like of pulse records -> a C-contiguous PULSE_DTYPE array."""
    a = np.asarray(pulses)
    if a.dtype != PULSE_DTYPE:
        if a.dtype.names:
            b = np.zeros(a.shape, PULSE_DTYPE)
            for n in PULSE_DTYPE.names:
                b[n] = a[n] if n in a.dtype.names else 0
            a = b
        else:
            raise TypeError(f"pulses must be a structured array of PULSE_DTYPE, got {a.dtype}")
    return np.ascontiguousarray(a.reshape(-1))


class Decoder:
    """The firmware's pulse decoder.  tick_hz/counter_bits default to the board's.
    rate_correction=False: angles from the nominal rotor period (as libsurvive computes
    them) instead of the one measured in receiver ticks (rate_ppm)."""

    CHUNK = 8192

    def __init__(self, tick_hz: int | None = None, counter_bits: int | None = None,
                 n_channels: int | None = None, n_stations: int = 2,
                 centre_floor: bool = False, rate_correction: bool = True):
        self.tick_hz = int(tick_hz if tick_hz is not None else _INFO["tick_hz"])
        self.counter_bits = int(counter_bits if counter_bits is not None else _INFO["counter_bits"])
        if n_channels is None:
            n_channels = min(_INFO["max_channels"], _INFO["LH_MAX_CHANNELS"])
        self.n_channels = int(n_channels)
        self.n_stations = int(n_stations)
        if not 1 <= self.n_channels <= _INFO["LH_MAX_CHANNELS"]:
            raise ValueError(f"n_channels {n_channels} outside 1..{_INFO['LH_MAX_CHANNELS']}")
        if not 1 <= self.n_stations <= _INFO["LH_MAX_STATIONS"]:
            raise ValueError(f"n_stations {n_stations} outside 1..{_INFO['LH_MAX_STATIONS']}")
        if not 1 <= self.counter_bits <= 32 or not 0 < self.tick_hz <= 0xFFFFFFFF:
            # lh_config_t holds a uint32: ctypes would truncate a larger rate silently
            raise ValueError("counter_bits must be 1..32 and tick_hz in 1..2^32-1")
        self._state = ct.create_string_buffer(int(_LIB.lh_decoder_size()))
        flags = (CFG_CENTRE_FLOOR if centre_floor else 0) | \
            (0 if rate_correction else CFG_NOMINAL_RATE)
        cfg = _Config(self.tick_hz, self.counter_bits, self.n_channels, self.n_stations, flags)
        _LIB.lh_decoder_init(self._state, ct.byref(cfg))
        self._out = np.zeros(self.CHUNK + _INFO["frame_queue"], FRAME_DTYPE)

    def _collect(self, raws: list) -> Frames:
        if not raws:
            return Frames.empty(self.n_channels, self.n_stations)
        return _frames_from_raw(np.concatenate(raws), self.n_channels, self.n_stations)

    def feed(self, pulses) -> Frames:
        p = as_pulses(pulses)
        raws = []
        for i in range(0, len(p), self.CHUNK):
            chunk = p[i:i + self.CHUNK]
            n = _LIB.lh_decoder_run(self._state, chunk.ctypes.data, len(chunk),
                                    self._out.ctypes.data, len(self._out))
            if n:
                raws.append(self._out[:n].copy())
        return self._collect(raws)

    def flush(self) -> Frames:
        _LIB.lh_decoder_flush(self._state)
        n = _LIB.lh_decoder_run(self._state, None, 0, self._out.ctypes.data, len(self._out))
        return self._collect([self._out[:n].copy()] if n else [])

    @property
    def locked(self) -> bool:
        return bool(_LIB.lh_decoder_locked(self._state))

    @property
    def rate_ppm(self) -> float:
        """The receiver's clock rate against the stations', measured from the slot period
        (ppm, positive: receiver ticks fast); NaN before it was measured."""
        return float(_LIB.lh_decoder_rate_ppm(self._state))

    @property
    def stats(self) -> dict:
        s = _LIB.lh_decoder_stats(self._state).contents
        return {n: int(getattr(s, n)) for n in STATS_FIELDS}

    def ootx_counters(self, station: int) -> dict:
        o = _LIB.lh_decoder_ootx(self._state, station).contents
        return {k: int(getattr(o, k)) for k in ("frames_ok", "crc_errors", "framing_errors",
                                                "aborted")}

    @property
    def ootx(self) -> dict:
        """station index -> the last good OOTX frame's decoded fields, or None."""
        out = {}
        for s in range(self.n_stations):
            info = _LIB.lh_decoder_ootx(self._state, s).contents.info
            if not info.valid:
                out[s] = None
                continue
            out[s] = {
                "id": int(info.id), "id_hex": f"{int(info.id):08x}",
                "fw_version": int(info.fw_version), "protocol": int(info.fw_version) & 0x3F,
                "phase": list(info.phase), "tilt": list(info.tilt),
                "unlock_count": int(info.unlock_count), "hw_version": int(info.hw_version),
                "curve": list(info.curve), "accel_dir": list(info.accel_dir),
                "gibphase": list(info.gibphase), "gibmag": list(info.gibmag),
                "mode": int(info.mode), "faults": int(info.faults),
                "payload": bytes(info.payload[:info.payload_len]),
            }
        return out


# ---- wire -----------------------------------------------------------------------------------
def crc32(data: bytes, crc: int = 0) -> int:
    return int(_LIB.lh_crc32(crc, data, len(data)))


def cobs_encode(data: bytes) -> bytes:
    cap = len(data) + len(data) // 254 + 2
    out = (ct.c_uint8 * cap)()
    src = (ct.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
    n = _LIB.lh_cobs_encode(src, len(data), out, cap)
    return bytes(out[:n])


def cobs_decode(data: bytes) -> bytes | None:
    out = (ct.c_uint8 * max(1, len(data)))()
    src = (ct.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
    n = _LIB.lh_cobs_decode(src, len(data), out, len(data))
    return None if n == ct.c_size_t(-1).value else bytes(out[:n])


def encode_frame(type: int, seq: int, payload: bytes) -> bytes:  # noqa: A002
    """One wire frame: COBS(header | payload | crc32) + 0x00 (the C encoder)."""
    payload = bytes(payload)
    if len(payload) > _INFO["max_payload"]:
        raise ValueError(f"payload of {len(payload)} bytes > {_INFO['max_payload']}")
    out = (ct.c_uint8 * _INFO["max_encoded"])()
    src = (ct.c_uint8 * max(1, len(payload))).from_buffer_copy(payload or b"\0")
    n = _LIB.lh_frame_encode(int(type) & 0xFF, int(seq) & 0xFFFF, src, len(payload), out,
                             _INFO["max_encoded"])
    if n == 0:
        raise ValueError("frame did not encode")
    return bytes(out[:n])


class FrameReader:
    """Streaming frame reader (the C one): feed bytes in any chunks, get intact frames."""

    def __init__(self):
        self._r = _Reader()
        _LIB.lh_frame_reader_init(ct.byref(self._r))

    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]:
        data = bytes(data)
        buf = (ct.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
        base = ct.addressof(buf)
        got = ct.c_bool(False)
        pos, out = 0, []
        while pos < len(data):
            ptr = ct.cast(base + pos, ct.POINTER(ct.c_uint8))
            used = _LIB.lh_frame_reader_feed(ct.byref(self._r), ptr, len(data) - pos,
                                             ct.byref(got))
            pos += used
            if got.value:
                r = self._r
                out.append((int(r.type), int(r.seq), ct.string_at(r.payload, r.payload_len)))
        return out

    def frames(self, chunks):
        """Generator over (type, seq, payload) for an iterable of byte chunks."""
        for c in chunks:
            yield from self.feed(c)

    @property
    def stats(self) -> dict:
        s = self._r.stats
        return {n: int(getattr(s, n)) for n in READER_STATS_FIELDS}

    @property
    def pending(self) -> int:
        """Bytes held of a frame not yet delimited: at the end of a stream, a cut-off frame."""
        return 0 if self._r.skipping else int(self._r.n)


def encode_angles_payload(frames: Frames, i: int) -> bytes:
    """ANGLES payload (WIRE.md) of frame i of a Frames batch."""
    ch, S = frames.valid.shape[1], frames.valid.shape[2]
    raw = np.zeros(1, FRAME_DTYPE)
    raw["cycle"], raw["t_ref"] = frames.cycle[i], frames.t_ref[i]
    sh = np.arange(S * 2)
    bits = (frames.valid[i].reshape(ch, S * 2).astype(np.uint16) << sh).sum(axis=1) | \
        (frames.extrapolated[i].reshape(ch, S * 2).astype(np.uint16) << (sh + 8)).sum(axis=1)
    raw["valid"][0, :ch] = bits
    raw["angle"][0, :ch, :S] = np.nan_to_num(frames.angle[i])
    raw["t_hit"][0, :ch, :S] = frames.t_hit[i]
    out = (ct.c_uint8 * _INFO["max_payload"])()
    n = _LIB.lh_angles_payload_encode(raw.ctypes.data, ch, S, out, _INFO["max_payload"])
    if n == 0:
        raise ValueError("frame does not fit an ANGLES payload")
    return bytes(out[:n])


def decode_angles_payload(payload: bytes, n_channels: int, n_stations: int) -> Frames:
    raw = np.zeros(1, FRAME_DTYPE)
    src = (ct.c_uint8 * max(1, len(payload))).from_buffer_copy(payload or b"\0")
    if not _LIB.lh_angles_payload_decode(src, len(payload), raw.ctypes.data):
        raise ValueError("malformed ANGLES payload")
    return _frames_from_raw(raw, n_channels, n_stations)


# ---- the board's constants in its headers ------------------------------------------------------
def header_defines(path) -> dict[str, int]:
    """The integer `#define LH_...` constants of a firmware header (the one reader of them:
    twin/board.py uses it for lh_wire.h)."""
    out = {}
    for name, value in re.findall(r"^\s*#define\s+(LH_\w+)\s+(0[xX][0-9a-fA-F]+|\d+)[uUlL]*\b",
                                  Path(path).read_text(encoding="utf-8"), flags=re.M):
        out[name] = int(value, 0)
    return out

"""libsurvive recordings (`.rec.gz` / `.rec`): real Lighthouse V1 pulses of any device, the
device's configuration, the stations' poses, and libsurvive's own angles and poses to check
the project against (docs/formats.md, "Other receivers").

Line kinds used (libsurvive `src/survive_recording.c`; see
`../shared/data/libsurvive-lh1/README.md`):
  `<t> <dev> C <sensor> <start_ticks> <length_ticks>`  raw pulse, 48 MHz, 32-bit counter;
        sensor is the *raw* input, before the device's channel map
  `<t> <dev> A <sensor> <acode> <timecode> <length_s> <angle_rad> <lh>`  libsurvive's angle;
        sensor is the model index *after* the channel map (libsurvive's handle_lightcap applies
        `so->channel_map[raw]` after recording the C line); timecode is the pulse's start
        tick, acode bit 0 the axis
  `<t> <dev> CONFIG <json>`  device configuration: `lighthouse_config.modelPoints`,
        `modelNormals`, `channelMap`, and body frames (`trackref_from_head`, ...)
  `<t> <dev> POSE x y z qw qx qy qz`  libsurvive's pose of the device
  `<t> <lh> LH_POSE x y z qw qx qy qz`  libsurvive's pose of station `lh`, in its station frame
        (looks along -z, y up: LIBSURVIVE_TO_STATION)
`<t>` is the host's clock when libsurvive wrote the line: it lags the light by the host's
processing (0.3 ms at rest, up to 60 ms on the real capture once the solver runs).

Station mapping.  The decoder numbers stations by flash position in the slot (0 = first).
libsurvive's `disambiguator_statebased.c` state table puts its lighthouse 1 ("B") at tick 0
of a slot group and lighthouse 0 ("A/c") at tick 20000, i.e. `lh = 1 - station` for two
stations (`lh = 0` for a single mode-A station): station_to_lh / lh_to_station, the one home
of that rule.  compare_libsurvive() also reports the data-driven check (how many matches
each mapping would give).

Time origin of angles from a recording (time_base): the device's ticks, unwrapped, mapped
onto the recording's host clock with the offset of its least delayed C line,
  t_s = t_host_min_lag + (ticks - first_tick) / 48 MHz,
so that angles, poses and libsurvive's POSE lines share one clock.  A POSE line's time is the
tick of the last pulse libsurvive had read before writing it, on the same clock (its own host
stamp lags by the host's load).
"""
from __future__ import annotations

import gzip
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError
from .limits import MAX_CHANNELS

from .firmware import PULSE_DTYPE, PULSE_F_WIDTH_SATURATED, Decoder

LIBSURVIVE_TICK_HZ = 48_000_000
LIBSURVIVE_COUNTER_BITS = 32
#: libsurvive stamps each line with seconds since the start; a step back by more than this
#: is a second recording appended to the first (its decode would double-count matches).
TIME_BACK_MAX_S = 1.0
# Our station axes (x forward, y left, z up; docs/design.md) in libsurvive's station frame,
# which looks along -z with y up: x_station = -z, y_station = -x, z_station = y (found by
# fitting the ideal model over the 24 axis permutations on the real capture).
LIBSURVIVE_TO_STATION = ((0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0))

ANGLE_DTYPE = np.dtype([("sensor", "<i4"), ("acode", "<i4"), ("timecode", "<u4"),
                        ("length_s", "<f8"), ("angle", "<f8"), ("lh", "<i4")])


@dataclass
class Recording:
    device: str
    n_channels: int
    pulses: np.ndarray   # PULSE_DTYPE, in file order
    angles: np.ndarray   # ANGLE_DTYPE, libsurvive's A lines, in file order
    config: dict | None
    devices: list[str]
    pulse_host_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # C lines' host time
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # POSE: x y z qw qx qy qz
    pose_host_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pose_pulse_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # last C before
    lh_poses: dict = field(default_factory=dict)   # lh -> (7,) libsurvive station pose
    path: str = ""

    @property
    def channel_map(self) -> np.ndarray:
        """raw channel -> model index (-1: unused), from CONFIG; identity without one."""
        return channel_map(self.config, self.n_channels, self.path)


def _open(path: Path):
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    return gzip.open(path, "rt") if gz else open(path, "rt")


def is_recording(path) -> bool:
    """A libsurvive recording (gzip, or text lines `<time> <device> <KIND> ...`), not a capture."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(256)
    except OSError:
        return False
    if head[:2] == b"\x1f\x8b":
        return True
    parts = head.split(b"\n", 1)[0].split()
    try:
        float(parts[0])
        return len(parts) >= 3
    except (ValueError, IndexError):
        return False


def _model_count(cfg: dict | None) -> int | None:
    lc = (cfg or {}).get("lighthouse_config") or {}
    for key in ("modelPoints", "modelNormals"):
        v = lc.get(key)
        if isinstance(v, list) and v:
            return len(v)
    return None


def _channels_from_config(cfg: dict | None) -> int | None:
    lc = (cfg or {}).get("lighthouse_config") or {}
    v = lc.get("channelMap")
    if isinstance(v, list) and v:
        return len(v)
    return _model_count(cfg)


def channel_map(cfg: dict | None, n_channels: int, path="") -> np.ndarray:
    """(n_channels,) int: raw input -> model index (libsurvive's so->channel_map; -1 unused).
    Identity where CONFIG has no channelMap.  Raises InputError on a malformed map."""
    lc = (cfg or {}).get("lighthouse_config") or {}
    cm = lc.get("channelMap")
    out = np.full(n_channels, -1, int)
    if cm is None:
        n = _model_count(cfg) or n_channels
        out[:min(n, n_channels)] = np.arange(min(n, n_channels))
        return out
    if not isinstance(cm, list) or not all(isinstance(v, int) and not isinstance(v, bool)
                                           for v in cm):
        raise InputError(path, "CONFIG.lighthouse_config.channelMap", "expected integers")
    n_model = _model_count(cfg)
    vals = [v for v in cm if v >= 0]
    if n_model is not None and any(v >= n_model for v in vals):
        raise InputError(path, "CONFIG.lighthouse_config.channelMap",
                         f"maps to model index {max(vals)}, but there are {n_model} model points")
    if len(set(vals)) != len(vals):
        raise InputError(path, "CONFIG.lighthouse_config.channelMap",
                         "two raw channels map to one model index")
    k = min(len(cm), n_channels)
    out[:k] = cm[:k]
    return out


def _floats(parts, n, path, lineno, kind):
    try:
        v = [float(x) for x in parts[:n]]
    except ValueError:
        v = []
    if len(v) != n:
        raise InputError(path, f"line {lineno}", f"malformed {kind} line: expected {n} numbers")
    return v


def read_recordings(path, devices=None) -> dict[str, Recording]:
    """Every device with pulses (or those named): pulses (C lines), libsurvive's angles (A),
    poses (POSE), configuration (CONFIG), and the stations' poses (LH_POSE), in one pass.
    Raises InputError (file not found, unreadable, malformed line, a named device without
    pulses)."""
    want = None if devices is None else set(devices)
    per: dict[str, dict] = {}
    order, lh_poses, has_pulses = [], {}, {}     # has_pulses: an ordered set
    last_t: dict[str, float] = {}

    def dev_data(dev):
        d = per.get(dev)
        if d is None:
            d = per[dev] = {"C": [], "Ct": [], "A": [], "P": [], "Pt": [], "Pi": [], "cfg": None}
        return d
    try:
        with _open(path) as f:
            for lineno, line in enumerate(f, start=1):
                parts = line.split(None, 3)
                if len(parts) < 3:
                    continue
                dev, kind = parts[1], parts[2]
                try:
                    t = float(parts[0])
                except ValueError:
                    raise InputError(path, f"line {lineno}", f"the first field is a time in s, "
                                     f"got {parts[0][:20]!r}") from None
                before = last_t.get(dev, -np.inf)   # per device: a file may hold them in turn
                if t < before - TIME_BACK_MAX_S:
                    raise InputError(path, f"line {lineno}", f"{dev}: time goes back from "
                                     f"{before:g} to {t:g} s: recordings concatenated? split them")
                last_t[dev] = max(before, t)
                if dev not in order:
                    order.append(dev)
                if kind == "LH_POSE":
                    try:
                        lh_poses[int(dev)] = np.array(_floats(parts[3].split(), 7, path, lineno,
                                                              kind))
                    except (ValueError, IndexError):
                        raise InputError(path, f"line {lineno}", "malformed LH_POSE line") from None
                    continue
                if kind == "C":
                    has_pulses.setdefault(dev, None)
                if want is not None and dev not in want:
                    continue
                try:
                    if kind == "C":
                        d = dev_data(dev)
                        s, r, w = parts[3].split()[:3]
                        ch, rise, width = int(s), int(r), int(w)
                        if not 0 <= ch < MAX_CHANNELS or not 0 <= rise < 2**LIBSURVIVE_COUNTER_BITS \
                                or width < 0:
                            raise InputError(path, f"line {lineno}", f"C line out of range "
                                             f"(sensor 0..{MAX_CHANNELS - 1}, ticks 0..2^32-1, "
                                             f"length >= 0): {line.strip()[:80]!r}")
                        d["C"].append((ch, rise, width))
                        d["Ct"].append(float(parts[0]))
                    elif kind == "A":
                        a = parts[3].split()
                        dev_data(dev)["A"].append((int(a[0]), int(a[1]), int(a[2]), float(a[3]),
                                                   float(a[4]), int(a[5])))
                    elif kind == "POSE":
                        d = dev_data(dev)
                        d["P"].append(_floats(parts[3].split(), 7, path, lineno, kind))
                        d["Pt"].append(float(parts[0]))
                        d["Pi"].append(len(d["C"]) - 1)
                    elif kind == "CONFIG":
                        d = dev_data(dev)
                        if d["cfg"] is None and len(parts) > 3:
                            try:
                                d["cfg"] = json.loads(parts[3])
                            except json.JSONDecodeError as e:
                                raise InputError(path, f"line {lineno}",
                                                 f"CONFIG is not JSON: {e}") from None
                except (ValueError, IndexError):
                    raise InputError(path, f"line {lineno}", f"malformed {kind} line: "
                                     f"{line.strip()[:80]!r}") from None
    except EOFError:   # a .gz cut off mid-write: keep every line before the cut, and say so
        n = sum(len(d["C"]) for d in per.values())
        print(f"warning: {path}: the recording ends mid-stream (truncated .gz); "
              f"using the {n} pulses before the cut", file=sys.stderr)
    except (OSError, UnicodeDecodeError) as e:   # not gzip, or corrupt
        raise InputError(path, None, f"cannot read the recording: {e}") from None
    with_pulses = list(has_pulses)
    for dev in (devices or []):
        if dev not in with_pulses:
            raise InputError(path, "device", f"no C (pulse) lines for device {dev!r}; devices "
                             f"with pulses in the recording: {with_pulses or 'none'}")
    if not with_pulses:
        raise InputError(path, "device", f"no C (pulse) lines in the recording; devices: "
                         f"{order or 'none'}")
    out = {}
    for dev in (devices or with_pulses):
        d = per[dev]
        raw = np.array(d["C"], dtype=np.int64).reshape(-1, 3)
        p = np.zeros(len(raw), PULSE_DTYPE)
        p["rise"] = (raw[:, 1] & 0xFFFFFFFF).astype(np.uint32)
        sat = raw[:, 2] > 0xFFFF
        p["width"] = np.minimum(raw[:, 2], 0xFFFF).astype(np.uint16)
        p["flags"] = np.where(sat, PULSE_F_WIDTH_SATURATED, 0).astype(np.uint8)
        p["channel"] = np.clip(raw[:, 0], 0, 255).astype(np.uint8)
        ang = np.array(d["A"], dtype=ANGLE_DTYPE) if d["A"] else np.zeros(0, ANGLE_DTYPE)
        n_ch = max(_channels_from_config(d["cfg"]) or 0, int(raw[:, 0].max()) + 1)
        out[dev] = Recording(dev, int(n_ch), p, ang, d["cfg"], order,
                             np.array(d["Ct"]), np.array(d["P"]).reshape(-1, 7),
                             np.array(d["Pt"]), np.array(d["Pi"], dtype=int), dict(lh_poses),
                             str(path))
    return out


def read_recording(path, device: str = "HMD") -> Recording:
    """Pulses (C lines), reference angles (A lines), poses and configuration of one device.
    Raises InputError as read_recordings."""
    return read_recordings(path, [device])[device]


def decode_recording(rec: Recording, n_stations: int = 2, rate_correction: bool = False):
    """The firmware decoder (through the binding) over one device's pulses: (decoder, frames).
    rate_correction: angles corrected by the receiver's measured clock rate (the project's
    angles, decode_device) or not (libsurvive's, to compare with).  Raises InputError when
    the device has more inputs than the decoder takes."""
    from .firmware import board_info
    limit = board_info()["LH_MAX_CHANNELS"]
    if rec.n_channels > limit:
        raise InputError(rec.path or None, "device", f"{rec.device}: {rec.n_channels} inputs, "
                         f"the decoder takes at most {limit} (LH_MAX_CHANNELS)")
    # centre_floor: libsurvive takes the pulse centre at whole ticks; matching its convention
    # is what makes a difference an error rather than a rounding.  libsurvive uses the nominal
    # rotor period (the capture's clock is -6.8 ppm off: up to 1.7e-5 rad of difference with
    # the decoder's correction on).
    dec = Decoder(tick_hz=LIBSURVIVE_TICK_HZ, counter_bits=LIBSURVIVE_COUNTER_BITS,
                  n_channels=rec.n_channels, n_stations=n_stations, centre_floor=True,
                  rate_correction=rate_correction)
    frames = dec.feed(rec.pulses)
    frames = frames + dec.flush()
    return dec, frames


def station_to_lh(station: int, n_stations: int = 2) -> int:
    """libsurvive's lighthouse index of the decoder's station (flash position)."""
    return 0 if n_stations == 1 else (n_stations - 1 - station)


def lh_to_station(lh: int, n_stations: int = 2) -> int:
    """The decoder's station index (flash position) of libsurvive's lighthouse `lh`."""
    return 0 if n_stations == 1 else (n_stations - 1 - lh)


def station_rotation_from_libsurvive(quat_wxyz) -> Rotation:
    """libsurvive's world_from_lighthouse rotation -> our world_from_station (station frame of
    docs/design.md: x forward, y left, z up)."""
    from .geometry import quat_wxyz_to_rotation
    r = quat_wxyz_to_rotation(np.asarray(quat_wxyz, float)).as_matrix()
    return Rotation.from_matrix(r @ np.array(LIBSURVIVE_TO_STATION).T)


# ---------------------------------------------------------------- the time base
@dataclass
class TimeBase:
    """Device ticks -> seconds on the recording's host clock (module docstring)."""

    first_tick: int
    host_s: float          # host time of first_tick, from the least delayed C line
    tick_hz: int = LIBSURVIVE_TICK_HZ

    def seconds(self, ticks_since_first) -> np.ndarray:
        return self.host_s + np.asarray(ticks_since_first, float) / self.tick_hz


def time_base(rec: Recording) -> tuple[TimeBase, np.ndarray]:
    """The recording's time base and every pulse's ticks since the first pulse (unwrapped in
    file order)."""
    from .pipeline import unwrap_ticks
    first = int(rec.pulses["rise"][0])
    ticks = unwrap_ticks(rec.pulses["rise"], first, LIBSURVIVE_COUNTER_BITS)
    if len(rec.pulse_host_s) == len(ticks) and len(ticks):
        host = float(np.min(rec.pulse_host_s - ticks / LIBSURVIVE_TICK_HZ))
    else:
        host = 0.0
    return TimeBase(first, host), ticks


def libsurvive_poses(rec: Recording, tb: TimeBase | None = None, ticks=None):
    """libsurvive's POSE lines of the device: (t_s on the time base, (n, 3) positions,
    (n, 4) quaternions w-first), in the frame libsurvive reports; of several lines after the
    same pulse, the last."""
    if tb is None:
        tb, ticks = time_base(rec)
    idx = np.clip(rec.pose_pulse_index, 0, max(len(ticks) - 1, 0))
    ok = rec.pose_pulse_index >= 0
    t = tb.seconds(np.asarray(ticks)[idx]) if len(ticks) else np.zeros(len(idx))
    q = rec.poses[:, 3:7]
    q = q / np.linalg.norm(q, axis=1, keepdims=True).clip(1e-12)
    t, pos, q = t[ok], rec.poses[ok, :3], q[ok]
    # several POSE lines after one pulse (libsurvive refines as it goes): keep the last one
    last = np.append(np.diff(t) > 0, True)
    return t[last], pos[last], q[last]


# ---------------------------------------------------------------- the device's rig
# The estimator's upright prior for an imported device (config.Node.prior_cone_deg).  A head
# faces anywhere from straight up to about 60 deg below the horizon (looking at the floor),
# and the photodiode frame's z axis is the visor's forward direction (its modelNormals point
# +z on the front face): 150 deg from up.  A hand-held device (controller, tracker) takes any
# orientation: 180 deg, no constraint (its many photodiodes leave no mirror solution to pick).
PRIOR_CONE_DEG = {"hmd": 150.0}
HANDHELD_PRIOR_CONE_DEG = 180.0


def device_frames(cfg: dict, path="") -> dict[str, dict]:
    """The body frames CONFIG gives -> {name: {"position", "quat_wxyz"}}: the frame's origin
    and axes in the photodiode ('trackref') frame.  Two spellings (libsurvive
    src/survive_default_devices.c): `trackref_from_<name>` = [qx, qy, qz, qw, x, y, z]
    (vive_json_pose_to_survive_pose: the scalar part is the 4th), and a `<name>` block with
    `position`, `plus_x`, `plus_z` (the frame's x and z axes).  Raises InputError on a
    malformed entry."""
    out = {}

    def numbers(v, n):
        return (isinstance(v, list) and len(v) == n
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v))
    for key, v in (cfg or {}).items():
        if key.startswith("trackref_from_"):
            name = key[len("trackref_from_"):]
            q = np.array([v[3], v[0], v[1], v[2]], float) if numbers(v, 7) else np.zeros(4)
            if abs(np.linalg.norm(q) - 1.0) > 1e-3:
                raise InputError(path, f"CONFIG.{key}", "expected [qx, qy, qz, qw, x, y, z] with "
                                 "a unit quaternion")
            out[name] = {"position": [float(x) for x in v[4:7]],
                         "quat_wxyz": [float(x) for x in q / np.linalg.norm(q)]}
    for name in ("head", "imu"):
        v = (cfg or {}).get(name)
        if name in out or not isinstance(v, dict) or "plus_x" not in v:
            continue
        if not all(numbers(v.get(k), 3) for k in ("position", "plus_x", "plus_z")):
            raise InputError(path, f"CONFIG.{name}", "expected position, plus_x, plus_z (3 each)")
        x, z = np.array(v["plus_x"], float), np.array(v["plus_z"], float)
        if np.linalg.norm(x) < 1e-9 or abs(np.dot(x, z)) > 1e-3 * np.linalg.norm(x) * np.linalg.norm(z):
            raise InputError(path, f"CONFIG.{name}.plus_x", "plus_x and plus_z must be orthogonal")
        x, z = x / np.linalg.norm(x), z / np.linalg.norm(z)
        from .geometry import rotation_to_quat_wxyz
        r = Rotation.from_matrix(np.stack([x, np.cross(z, x), z], axis=1))
        out[name] = {"position": [float(t) for t in v["position"]],
                     "quat_wxyz": [float(t) for t in rotation_to_quat_wxyz(r)]}
    return out


def device_rig(rec: Recording):
    """The device as a one-node rig: its photodiodes (modelPoints, modelNormals) on the raw
    channels the channel map assigns them, named `s<model index>` (libsurvive's sensor
    index), its body frames, and a prior fitting the device.  Raises InputError when CONFIG
    lacks the photodiodes."""
    from .config import Node, Photodiode, Rig, parse_rig
    cfg = rec.config or {}
    lc = cfg.get("lighthouse_config") or {}
    field_ = "CONFIG.lighthouse_config"
    if not cfg:
        raise InputError(rec.path or None, "CONFIG", f"device {rec.device!r} has no CONFIG line: "
                         "its photodiode positions are unknown")
    try:
        pts = np.array(lc["modelPoints"], float).reshape(-1, 3)
        nrm = np.array(lc["modelNormals"], float).reshape(-1, 3)
    except (KeyError, TypeError, ValueError):
        raise InputError(rec.path or None, field_ + ".modelPoints",
                         f"device {rec.device!r}: expected modelPoints and modelNormals, "
                         "(n, 3) each") from None
    if len(pts) != len(nrm):
        raise InputError(rec.path or None, field_ + ".modelNormals",
                         f"{len(nrm)} normals for {len(pts)} points")
    cmap = rec.channel_map
    pds = []
    for raw, m in enumerate(cmap):
        if 0 <= m < len(pts):
            pds.append(Photodiode(f"s{m}", raw, pts[m], nrm[m]))
    cls = str(cfg.get("device_class", "")).lower()
    name = rec.device.replace("/", "_")
    node = Node(name, pds, None, PRIOR_CONE_DEG.get(cls, HANDHELD_PRIOR_CONE_DEG))
    doc = Rig([node]).to_dict()
    frames = device_frames(cfg, rec.path)
    if frames:
        doc["nodes"][0]["frames"] = frames
    # through the rig parser: the imported rig obeys every rule a hand-written one does
    return parse_rig(doc, f"{rec.path} ({rec.device} CONFIG)"), doc


# ---------------------------------------------------------------- the stations
def read_stations_json(path) -> dict[int, dict]:
    """libsurvive's config sidecar (`lighthouses.json`: `lighthouseN` -> pose, fcal*, id) ->
    {lh: {"pose": (7,) or None, "calibration": {field: [h, v]} or None, "id": int or None,
    "mode": int or None}}.  Raises InputError naming the file and field."""
    from .config import read_document
    doc = read_document(path)
    out = {}
    for key, v in doc.items():
        if not key.startswith("lighthouse"):
            continue
        try:
            lh = int(key[len("lighthouse"):])
        except ValueError:
            raise InputError(path, key, "expected lighthouse<N>") from None
        if not isinstance(v, dict):
            raise InputError(path, key, "expected an object")

        def nums(k, n):
            x = v.get(k)
            if x is None:
                return None
            try:
                a = [float(t) for t in x]
            except (TypeError, ValueError):
                a = []
            if len(a) != n or not np.all(np.isfinite(a)):
                raise InputError(path, f"{key}.{k}", f"expected {n} numbers, got {x!r}")
            return a
        pose = nums("pose", 7)
        if pose is not None and v.get("PositionSet", "1") in ("0", 0):
            pose = None
        cal = {f: nums(k, 2) for f, k in SIDECAR_CALIBRATION.items()}
        cal = None if any(c is None for c in cal.values()) else cal
        ident = v.get("id_uint32", v.get("id"))
        try:
            ident = None if ident is None else int(ident) & 0xFFFFFFFF
            mode = None if v.get("mode") is None else int(v["mode"])
        except (TypeError, ValueError):
            raise InputError(path, f"{key}.id", f"not an integer: {ident!r}") from None
        out[lh] = {"pose": pose, "calibration": cal, "id": ident, "mode": mode}
    if not out:
        raise InputError(path, None, "no lighthouse<N> entries")
    return out


# libsurvive's names of the OOTX calibration fields (lighthouses.json) -> ours (OOTX v6)
SIDECAR_CALIBRATION = {"phase": "fcalphase", "tilt": "fcaltilt", "curve": "fcalcurve",
                       "gibphase": "fcalgibpha", "gibmag": "fcalgibmag"}


def station_count(rec: Recording, sidecar: dict | None = None) -> int:
    """Stations in the recording: the lighthouse indices libsurvive names (LH_POSE, its angles,
    the sidecar); 2 when none names any (the decoder's default slot group)."""
    from .firmware import board_info
    lhs = set(rec.lh_poses) | set(int(x) for x in np.unique(rec.angles["lh"])) | set(sidecar or {})
    n = (max(lhs) + 1) if lhs else 2
    limit = board_info()["LH_MAX_STATIONS"]
    if n > limit:
        raise InputError(rec.path or None, "LH_POSE", f"{n} stations; the decoder takes at most "
                         f"{limit} (LH_MAX_STATIONS)")
    return max(n, 1)


def station_name(lh: int) -> str:
    return f"LH{lh}"


def recording_stations(rec: Recording, ootx: dict, n_stations: int, sidecar: dict | None = None,
                       sidecar_path=None):
    """The stations as our station file has them: pose from the sidecar when given, else the
    recording's LH_POSE (converted to our station frame); calibration from the decoded OOTX
    (station index -> fields), else the sidecar's.  Returns (stations or None when a pose is
    missing, {name: {"pose": source, "calibration": source, "id": hex}}, note)."""
    from .config import OOTX_DEFAULTS, Station
    from .geometry import Calibration, StationPose
    info, stations, missing = {}, [], []
    for lh in range(n_stations):
        idx = lh_to_station(lh, n_stations)
        name = station_name(lh)
        side = (sidecar or {}).get(lh) or {}
        o = (ootx or {}).get(idx)
        if side.get("pose") is not None:
            pose, psrc = np.array(side["pose"]), f"{sidecar_path}"
        elif lh in rec.lh_poses:
            pose, psrc = rec.lh_poses[lh], "recording LH_POSE"
        else:
            pose, psrc = None, None
        if o:
            cal = Calibration(**{f: np.array(o[f], float) for f in Calibration.FIELDS})
            csrc = "decoded OOTX"
        elif side.get("calibration"):
            cal = Calibration(**{f: np.array(side["calibration"][f]) for f in Calibration.FIELDS})
            csrc = f"{sidecar_path}"
        else:
            cal, csrc = Calibration(), "none (no OOTX frame decoded)"
        ident = o["id"] if o else side.get("id")
        info[name] = {"lh": lh, "index": idx, "pose": psrc, "calibration": csrc,
                      "id": None if ident is None else f"{int(ident):08x}"}
        if pose is None:
            missing.append(name)
            continue
        od = dict(OOTX_DEFAULTS)
        for k in OOTX_DEFAULTS:
            if o and k in o:
                od[k] = o[k]
        if ident is not None:
            od["id"] = int(ident)
        if not o and side.get("mode") is not None:
            od["mode"] = side["mode"]
        stations.append(Station(name, idx, StationPose(np.array(pose[:3], float),
                                                       station_rotation_from_libsurvive(pose[3:7])),
                                cal, od))
    note = ""
    if missing:
        ids = ", ".join(f"{m} (OOTX id {info[m]['id'] or 'not decoded'})" for m in missing)
        note = (f"station poses missing for {ids}: the recording has no LH_POSE line for them "
                "and no --stations sidecar gave one; poses cannot be estimated until a station "
                "file is given (lhtwin estimate --stations)")
        return None, info, note
    return stations, info, note


# ---------------------------------------------------------------- one device to the open format
@dataclass
class DeviceImport:
    device: str
    angles: "object"          # formats.AngleTable
    rig: "object"             # config.Rig
    rig_doc: dict
    stations: list | None
    station_info: dict
    note: str
    ootx: dict                # station index -> decoded OOTX fields (no payload), or None
    stats: dict
    time_base: TimeBase
    truth: tuple | None       # (t_s, positions, quats) of the node frame, from libsurvive's POSE
    truth_frame: str
    n_angles_unmapped: int
    receiver_clock_ppm: float   # the decoder's measured rate (its angles corrected by it)


# libsurvive's POSE lines give the pose of this body frame of the device (CONFIG
# trackref_from_head): on the real capture our photodiode-frame poses agree with them to
# 0.4 mm / 0.3 deg through it, and differ by 21 mm / 176 deg without.
LIBSURVIVE_POSE_FRAME = "head"


def decode_device(rec: Recording, stations_json=None) -> DeviceImport:
    """One device of a recording into the project's terms: angles through the firmware decoder
    (its channel map honoured), its rig, the stations, the decoded OOTX, and libsurvive's poses
    as the node frame's.  Raises InputError (CONFIG, channel map, sidecar)."""
    from types import SimpleNamespace
    from .geometry import pose_in_frame
    from .pipeline import frames_to_angles
    sidecar = read_stations_json(stations_json) if stations_json else None
    rig, rig_doc = device_rig(rec)
    n_st = station_count(rec, sidecar)
    dec, frames = decode_recording(rec, n_st, rate_correction=True)
    ootx = {k: ({f: v for f, v in o.items() if f != "payload"} if o else None)
            for k, o in dec.ootx.items()}
    stations, info, note = recording_stations(rec, ootx, n_st, sidecar, stations_json)
    tb, ticks = time_base(rec)
    names = [SimpleNamespace(index=lh_to_station(lh, n_st), name=station_name(lh))
             for lh in range(n_st)]
    table = frames_to_angles(frames, rig, names, tick_hz=LIBSURVIVE_TICK_HZ,
                             counter_bits=LIBSURVIVE_COUNTER_BITS, t0_ticks=tb.first_tick)
    table.t_s = table.t_s + tb.host_s
    mapped = np.isin(np.arange(frames.valid.shape[1]), [p.channel for p in rig.nodes[0].photodiodes])
    unmapped = int(frames.valid[:, ~mapped].sum())
    truth, frame = None, ""
    if len(rec.poses):
        t, pos, q = libsurvive_poses(rec, tb, ticks)
        node = rig.nodes[0]
        if LIBSURVIVE_POSE_FRAME in node.frames:
            pos, q = pose_in_frame(pos, q, node.frames[LIBSURVIVE_POSE_FRAME], inverse=True)
            frame = (f"node frame (libsurvive's POSE of its {LIBSURVIVE_POSE_FRAME!r} frame "
                     f"through CONFIG trackref_from_{LIBSURVIVE_POSE_FRAME})")
        else:
            frame = ("as libsurvive reports it (CONFIG has no trackref_from_"
                     f"{LIBSURVIVE_POSE_FRAME}: not converted to the node frame)")
        truth = (t, pos, q)
    return DeviceImport(rec.device, table, rig, rig_doc, stations, info, note, ootx, dec.stats,
                        tb, truth, frame, unmapped, dec.rate_ppm)


def angles_meta(d: DeviceImport, rec_path) -> dict:
    """The angles' sidecar (`<angles stem>.meta.json`), as lhtwin decode writes for a capture:
    what lhtwin estimate needs to run with no further options."""
    from .config import stations_to_dict
    return {"rig": d.rig_doc,
            "stations": stations_to_dict(d.stations)["stations"] if d.stations else None,
            **({"stations_note": d.note} if d.note else {}),
            "capture": str(rec_path), "device": d.device, "angle_noise_sigma_rad": None,
            "ootx": {str(k): o for k, o in d.ootx.items() if o},
            "station_sources": d.station_info,
            "time_base": {"origin": "the recording's host clock (s); device ticks mapped "
                          "with the offset of the least delayed pulse line",
                          "first_tick": d.time_base.first_tick, "host_s": d.time_base.host_s,
                          "tick_hz": d.time_base.tick_hz},
            "decoder_stats": d.stats,
            "receiver_clock_ppm": None if np.isnan(d.receiver_clock_ppm) else d.receiver_clock_ppm,
            "angles_rate_corrected": True,
            "angles_on_unmapped_channels": d.n_angles_unmapped}


def import_recording(rec_path, out_dir, devices=None, stations_json=None) -> dict[str, dict]:
    """A libsurvive recording -> per device, the open format (docs/formats.md):
    `DEVICE.angles.csv` (+ `.meta.json`: rig, stations, decoded OOTX, time base, so that
    `lhtwin estimate DIR/DEVICE.angles.csv -o P.csv` runs as is), `DEVICE.rig.json`,
    `DEVICE.stations.json` (when every station has a pose), `DEVICE.ootx.json`,
    `DEVICE.libsurvive.truth.csv` (libsurvive's POSE lines, in the node frame).
    devices: names, default every device with pulses (one without a usable CONFIG is then
    skipped, with the reason).  Returns {device: {"angles": Path, ..., "notes": [str]}} (a
    skipped device: {"skipped": reason}).  Raises InputError on a bad recording or sidecar,
    or a named device that cannot be imported."""
    from .config import stations_to_dict
    from .formats import write_angles, write_json, write_truth
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out, None, f"cannot create the output folder: {e}") from None
    recs = read_recordings(rec_path, devices)
    result = {}
    for dev, rec in recs.items():
        try:
            d = decode_device(rec, stations_json)
        except InputError as e:
            if devices is not None or e.path == stations_json:
                raise
            result[dev] = {"skipped": str(e)}
            continue
        stem = dev.replace("/", "_")
        paths = {"angles": out / f"{stem}.angles.csv", "meta": out / f"{stem}.angles.meta.json",
                 "rig": out / f"{stem}.rig.json", "ootx": out / f"{stem}.ootx.json",
                 "stations": None, "truth": None, "notes": []}
        write_angles(paths["angles"], d.angles)
        write_json(paths["meta"], angles_meta(d, rec_path))
        write_json(paths["rig"], d.rig_doc)
        write_json(paths["ootx"], {str(station_to_lh(k, len(d.ootx))): o
                                   for k, o in d.ootx.items()})
        if d.stations:
            paths["stations"] = out / f"{stem}.stations.json"
            write_json(paths["stations"], stations_to_dict(d.stations))
        else:
            paths["notes"].append(d.note)
        if d.truth is not None:
            paths["truth"] = out / f"{stem}.libsurvive.truth.csv"
            t, pos, q = d.truth
            write_truth(paths["truth"], t, [d.rig.nodes[0].name], pos[:, None], q[:, None])
        else:
            paths["notes"].append("no POSE lines: no libsurvive poses to compare with")
        missing = [k for k, o in d.ootx.items() if not o]
        if missing:
            paths["notes"].append("no OOTX frame decoded for station(s) "
                                  + ", ".join(station_name(station_to_lh(k, len(d.ootx)))
                                              for k in missing))
        paths.update({"n_angles": len(d.angles), "n_pulses": int(len(rec.pulses)),
                      "n_truth": 0 if d.truth is None else len(d.truth[0]),
                      "truth_frame": d.truth_frame, "station_sources": d.station_info,
                      "angles_on_unmapped_channels": d.n_angles_unmapped})
        result[dev] = paths
    return result


def _decoded_table(frames, station_map, cmap) -> np.ndarray:
    """(n, 4) int64: model index (the raw channel through the channel map), lh, axis, centre
    tick; plus angles.  Angles on raw channels the map leaves unused are dropped."""
    idx = np.nonzero(frames.valid)
    fi, ch, st, ax = idx
    sensor = np.asarray(cmap)[ch]
    keep = sensor >= 0
    lh = np.asarray(station_map)[st]
    keys = np.stack([sensor, lh, ax, frames.t_hit[idx].astype(np.int64)], axis=1)
    return keys[keep], frames.angle[idx].astype(np.float64)[keep]


def _match(ref_keys: np.ndarray, dec_keys: np.ndarray):
    """Exact matches of rows (sensor, lh, axis, centre): index pairs."""
    def pack(k):
        return ((k[:, 0] * 4 + k[:, 1]) * 2 + k[:, 2]) * (1 << 33) + k[:, 3]
    rp, dp = pack(ref_keys), pack(dec_keys)
    order = np.argsort(dp, kind="stable")
    pos = np.searchsorted(dp[order], rp)
    pos = np.minimum(pos, len(dp) - 1) if len(dp) else pos
    ok = (len(dp) > 0) & (dp[order][pos] == rp) if len(dp) else np.zeros(len(rp), bool)
    ri, di = np.nonzero(ok)[0], order[pos[ok]]
    _, first = np.unique(di, return_index=True)   # one to one: a repeated A line matches once
    first.sort()
    return ri[first], di[first]


def _ootx_out(dec: Decoder, n_stations: int) -> dict:
    out = {}
    for s, info in dec.ootx.items():
        lh = str(station_to_lh(s, n_stations))
        if info is None:
            out[lh] = None
            continue
        out[lh] = {"id": info["id_hex"],
                   **{k: [float(x) for x in info[k]]
                      for k in ("phase", "tilt", "curve", "gibphase", "gibmag")},
                   "mode": info["mode"], "fw_version": info["fw_version"],
                   "station": s}
    return out


def compare_libsurvive(rec_path, device: str = "HMD", n_stations: int | None = None,
                       rec: Recording | None = None) -> dict:
    """Decode a recording's pulses with the firmware decoder; compare with libsurvive's A
    angles, matched on sensor (our raw channel through the device's channel map), lighthouse,
    axis and the pulse centre (start + length/2, the length taken from the C line of that
    pulse).  rec: the device's recording when already read.  Raises InputError as
    read_recordings."""
    rec = rec if rec is not None else read_recording(rec_path, device)
    n_stations = n_stations or station_count(rec)
    cmap = rec.channel_map
    dec, frames = decode_recording(rec, n_stations)
    ref = rec.angles
    # pulse widths by (sensor, start) to get libsurvive's centres
    p = rec.pulses
    # libsurvive's A sensor is the model index: its C line is on the raw channel mapped to it
    raw_of = np.full(max(int(cmap.max()) + 1, int(ref["sensor"].max(initial=0)) + 1), -1)
    raw_of[cmap[cmap >= 0]] = np.nonzero(cmap >= 0)[0]
    pk = p["channel"].astype(np.int64) * (1 << 32) + p["rise"].astype(np.int64)
    order = np.argsort(pk, kind="stable")
    rk = raw_of[ref["sensor"]].astype(np.int64) * (1 << 32) + ref["timecode"].astype(np.int64)
    pos = np.minimum(np.searchsorted(pk[order], rk), max(len(pk) - 1, 0))
    found = (pk[order][pos] == rk) if len(pk) else np.zeros(len(rk), bool)
    width = np.where(found, p["width"][order][pos], 0).astype(np.int64)
    centre = (ref["timecode"].astype(np.int64) + width // 2) & 0xFFFFFFFF
    ref_keys = np.stack([ref["sensor"], ref["lh"], ref["acode"] & 1, centre], axis=1).astype(np.int64)

    rule = [station_to_lh(s, n_stations) for s in range(n_stations)]
    dec_keys, dec_ang = _decoded_table(frames, rule, cmap)
    ri, di = _match(ref_keys, dec_keys)
    diff = np.abs(dec_ang[di] - ref["angle"][ri])
    # what a difference can be without being an error: the A line's 6-decimal print (5e-7)
    # plus float32 rounding on both sides (half a spacing each: our frame's angle, and
    # libsurvive's own single-precision arithmetic); or one whole tick (pi / 400000 at 48 MHz:
    # libsurvive's wrap arithmetic uses 0xFFFFFFFF, not 2^32, across a rollover)
    rounding = 5e-7 + np.spacing(np.abs(dec_ang[di]).astype(np.float32)).astype(float) + 1e-12
    tick = np.pi / 400000
    within = diff <= rounding
    one_tick = ~within & (np.abs(diff - tick) <= rounding)
    # data-driven check of the station mapping: the other assignment
    mapping_check = {"rule_matches": int(len(ri))}
    if n_stations == 2:
        k2, _ = _decoded_table(frames, rule[::-1], cmap)
        mapping_check["swapped_matches"] = int(len(_match(ref_keys, k2)[0]))
    # decoded angles whose pulse libsurvive assigned to another station/axis: wrong ones
    loose_ref = ref_keys[:, [0, 3]]
    loose_dec = dec_keys[:, [0, 3]]
    lr = loose_ref[:, 0] * (1 << 33) + loose_ref[:, 1]
    ld = loose_dec[:, 0] * (1 << 33) + loose_dec[:, 1]
    same_pulse = np.isin(ld, lr)
    matched_dec = np.zeros(len(dec_keys), bool)
    matched_dec[di] = True
    n_conflict = int(np.sum(same_pulse & ~matched_dec))
    n_ref = int(len(ref))
    return {
        "device": device,
        "n_channels": rec.n_channels,
        "channel_map": "identity" if np.array_equal(cmap, np.arange(len(cmap))) else
        [int(v) for v in cmap],
        "n_pulses": int(len(p)),
        "n_reference": n_ref,
        "n_decoded": int(len(dec_keys)),
        "n_matched": int(len(ri)),
        "n_reference_unmatched": n_ref - int(len(ri)),
        "n_decoded_extra": int(len(dec_keys) - len(di)),
        "n_decoded_conflicting": n_conflict,
        # null, not NaN, where undefined (no A lines: nothing to compare with): valid JSON
        "matched_fraction": float(len(ri) / n_ref) if n_ref else None,
        "max_abs_diff_rad": float(diff.max()) if len(diff) else None,
        "median_abs_diff_rad": float(np.median(diff)) if len(diff) else None,
        "diff_breakdown": {"within_print_rounding": int(within.sum()),
                           "beyond_5.3e-7": int((diff > 5.3e-7).sum()),
                           "one_tick": int(one_tick.sum()),
                           "unexplained": int((~within & ~one_tick).sum())},
        "n_frames": len(frames),
        "station_to_lh": {str(s): rule[s] for s in range(n_stations)},
        "mapping_check": mapping_check,
        "stats": dec.stats,
        "receiver_clock_ppm": None if np.isnan(dec.rate_ppm) else float(dec.rate_ppm),
        "ootx": _ootx_out(dec, n_stations),
    }


def format_comparison(r: dict) -> str:
    """The comparison as a few lines for the terminal."""
    head = (f"{r['device']}: {r['n_pulses']} pulses on {r['n_channels']} channels; "
            f"libsurvive angles {r['n_reference']}, ours {r['n_decoded']}")
    if r["matched_fraction"] is None or r["median_abs_diff_rad"] is None:
        return head + "\n" + ("no libsurvive angles (A lines) to compare with" if not
                              r["n_reference"] else "none of libsurvive's angles matched")
    lines = [head,
             f"matched_fraction {r['matched_fraction']:.4f} ({r['n_matched']} matched, "
             f"{r['n_reference_unmatched']} of libsurvive's missing, {r['n_decoded_conflicting']} "
             f"conflicting, {r['n_decoded_extra']} extra before libsurvive's lock)",
             f"|difference| median {r['median_abs_diff_rad']:.3g} rad, max {r['max_abs_diff_rad']:.3g} rad"
             + (f" ({r['diff_breakdown']['within_print_rounding']} within the print's rounding, "
                f"{r['diff_breakdown']['one_tick']} at one tick, "
                f"{r['diff_breakdown']['unexplained']} unexplained)" if "diff_breakdown" in r else "")]
    for lh, o in sorted(r["ootx"].items()):
        if o is None:
            lines.append(f"station lh{lh}: no OOTX frame decoded")
            continue
        cal = ", ".join(f"{k} [{o[k][0]:+.6f}, {o[k][1]:+.6f}]"
                        for k in ("phase", "tilt", "curve", "gibphase", "gibmag"))
        lines.append(f"station lh{lh}: id {o['id']}, {cal}")
    return "\n".join(lines)

"""Scene, rig and station files: the one place that knows their keys.

Every loader takes TOML (hand-written files) or JSON (what the tools write into captures and
sidecars) and validates field by field; a bad value raises InputError naming the file and the
field.  Paths inside a file are relative to that file.
"""
from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import limits
from .errors import InputError
from .geometry import CURVE_SIGN, Calibration, StationPose, look_at_rotation
from .rotations import quat_to_matrix


# ---------------------------------------------------------------- reading and field checks
def read_document(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    try:
        text = path.read_text(encoding="utf-8-sig")    # an editor's BOM is no key
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, None, f"cannot read: {e}") from None
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            doc = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, None, f"malformed {path.suffix.lstrip('.') or 'TOML'}: {e}") from None
    if not isinstance(doc, dict):
        raise InputError(path, None, "expected a table at the top level")
    return doc


def _finite(v) -> bool:
    """A real number a float can hold (TOML integers are unbounded: 10**400 is not one)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _show(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


class Fields:
    """Typed access to one table of a document, with errors that name file and field."""

    def __init__(self, table: Any, path, prefix: str):
        if not isinstance(table, dict):
            raise InputError(path, prefix, "expected a table")
        self.t, self.path, self.prefix = table, path, prefix

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, message: str) -> InputError:
        return InputError(self.path, self.name(key), message)

    def has(self, key: str) -> bool:
        return key in self.t

    def only(self, allowed) -> "Fields":
        """Raises InputError for a key outside `allowed` (a misspelt key is never ignored)."""
        unknown = sorted(set(self.t) - set(allowed))
        if unknown:
            raise self.error(unknown[0], f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return self

    def get(self, key: str, default=None):
        return self.t.get(key, default)

    def require(self, key: str):
        if key not in self.t:
            raise self.error(key, "missing")
        return self.t[key]

    def number(self, key: str, default: float | None = None, *, min: float | None = None,
               max: float | None = None) -> float:
        v = self.t.get(key, default) if default is not None else self.require(key)
        if not _finite(v):
            raise self.error(key, f"expected a finite number, got {_show(v)}")
        if min is not None and v < min:
            raise self.error(key, f"must be >= {min}, got {v}")
        if max is not None and v > max:
            raise self.error(key, f"must be <= {max}, got {v}")
        return float(v)

    def integer(self, key: str, default: int | None = None, *, min: int | None = None,
                max: int | None = None) -> int:
        v = self.t.get(key, default) if default is not None else self.require(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, f"expected an integer, got {_show(v)}")
        if (min is not None and v < min) or (max is not None and v > max):
            raise self.error(key, f"must be in [{min}, {max}], got {v}")
        return v

    def string(self, key: str, default: str | None = None) -> str:
        v = self.t.get(key, default) if default is not None else self.require(key)
        if not isinstance(v, str) or not v:
            raise self.error(key, f"expected a non-empty string, got {_show(v)}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self.t.get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, f"expected true or false, got {_show(v)}")
        return v

    def vector(self, key: str, n: int, default=None) -> np.ndarray:
        v = self.t.get(key, default) if default is not None else self.require(key)
        if (not isinstance(v, (list, tuple)) or len(v) != n
                or not all(_finite(x) for x in v)):
            raise self.error(key, f"expected {n} numbers (finite), got {_show(v)}")
        return np.array(v, dtype=float)

    def table(self, key: str, default: dict | None = None) -> "Fields":
        v = self.t.get(key, default) if default is not None else self.require(key)
        return Fields(v, self.path, self.name(key))

    def tables(self, key: str) -> list["Fields"]:
        v = self.require(key)
        if not isinstance(v, list) or not v:
            raise self.error(key, "expected a non-empty array of tables")
        return [Fields(x, self.path, f"{self.name(key)}[{i}]") for i, x in enumerate(v)]

    def path_to(self, key: str) -> Path:
        return (Path(self.path).parent / self.string(key)).resolve()


# ---------------------------------------------------------------- rig: nodes and photodiodes
@dataclass
class Photodiode:
    name: str
    channel: int
    position: np.ndarray  # (3,) node frame, m
    normal: np.ndarray    # (3,) node frame, unit


@dataclass
class Node:
    name: str
    photodiodes: list[Photodiode]
    body: str | None = None  # the MuJoCo body that carries the node frame
    # The estimator's upright prior for this node: half-angle of the cone around world up
    # that its z axis (the board normal) stays in; None: the estimator's default (60 deg, a
    # board lying face up as on the jig).  A board strapped to a body faces any way but down.
    prior_cone_deg: float | None = None
    # Named body frames of the node (e.g. an HMD's "head" and "imu"): name -> the frame's
    # origin and axes in the node frame, {"position": (3,), "quat_wxyz": (4,)}; a pose of the
    # node frame composed with one is the pose of that frame (node_from_frame).
    frames: dict = field(default_factory=dict)
    # How far each photodiode may sit from its stated position (1 sigma per axis, m): the
    # rig file's `photodiode_position_sigma_m` (top level, or per node to override); 0 = exact.
    # The estimator's consistency test and covariance take it into account.
    photodiode_position_sigma_m: float = 0.0

    @property
    def positions(self) -> np.ndarray:
        return np.array([p.position for p in self.photodiodes])

    @property
    def normals(self) -> np.ndarray:
        return np.array([p.normal for p in self.photodiodes])

    @property
    def channels(self) -> np.ndarray:
        return np.array([p.channel for p in self.photodiodes], dtype=int)


# A rig's declared mount tolerance of its nodes (the [construction] table of a rig file),
# 1 sigma: each node's photodiodes shifted and turned together (a board on a bar).  With the
# photodiodes' own photodiode_position_sigma_m, what the station calibration propagates into
# the stations' covariance (estimator/stations.py).
CONSTRUCTION_KEYS = ("node_mount_position_sigma_m", "node_mount_angle_sigma_deg")


@dataclass
class Rig:
    nodes: list[Node]
    source: str = ""
    construction: dict = field(default_factory=dict)  # CONSTRUCTION_KEYS -> float, "distances"

    def node(self, name: str) -> Node:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(name)

    def by_channel(self) -> dict[int, tuple[Node, int]]:
        return {p.channel: (n, i) for n in self.nodes for i, p in enumerate(n.photodiodes)}

    @property
    def n_channels(self) -> int:
        return 1 + max(p.channel for n in self.nodes for p in n.photodiodes)

    def to_dict(self) -> dict:
        return {"nodes": [{
            "name": n.name, **({"body": n.body} if n.body else {}),
            **({"prior_cone_deg": n.prior_cone_deg} if n.prior_cone_deg is not None else {}),
            **({"frames": {k: {"position": [float(v) for v in f["position"]],
                               "quat_wxyz": [float(v) for v in f["quat_wxyz"]]}
                           for k, f in n.frames.items()}} if n.frames else {}),
            **({"photodiode_position_sigma_m": n.photodiode_position_sigma_m}
               if n.photodiode_position_sigma_m else {}),
            "photodiodes": [{"name": p.name, "channel": p.channel,
                             "position": [float(v) for v in p.position],
                             "normal": [float(v) for v in p.normal]} for p in n.photodiodes]}
            for n in self.nodes], **({"construction": dict(self.construction)}
                                     if self.construction else {})}


def _parse_photodiodes(f: Fields, channel_base: int) -> list[Photodiode]:
    out, names = [], {}
    for pf in f.tables("photodiodes"):
        pf.only(("name", "channel", "position", "normal"))
        normal = pf.vector("normal", 3)
        norm = np.linalg.norm(normal)
        if norm < 1e-9:
            raise pf.error("normal", "must not be zero")
        channel = channel_base + pf.integer("channel", min=0, max=limits.MAX_CHANNELS - 1)
        if channel >= limits.MAX_CHANNELS:
            raise pf.error("channel", f"channel_base + channel = {channel} is beyond the "
                           f"decoder's {limits.MAX_CHANNELS} channels (0..{limits.MAX_CHANNELS - 1})")
        position = pf.vector("position", 3)
        if np.abs(position).max() > limits.NODE_MAX_RADIUS_M \
                or np.linalg.norm(position) > limits.NODE_MAX_RADIUS_M:
            raise pf.error("position", f"{np.abs(position).max():.3g} m from the node origin: "
                           f"a node's photodiodes lie within {limits.NODE_MAX_RADIUS_M:g} m "
                           "(positions are in metres)")
        name = pf.string("name")
        if name in names:
            raise pf.error("name", f"{name!r} already names photodiode {names[name]}: two "
                           "channels would carry one label")
        names[name] = len(out)
        for q in out:
            if np.linalg.norm(q.position - position) < limits.PHOTODIODE_MIN_SPACING_M:
                raise pf.error("position", f"{1e3 * np.linalg.norm(q.position - position):.2f} "
                               f"mm from {q.name}: closer than one photodiode package "
                               f"({1e3 * limits.PHOTODIODE_MIN_SPACING_M:g} mm)")
        out.append(Photodiode(name, channel, position, normal / norm))
    return out


def parse_rig(doc: dict, path) -> Rig:
    top = Fields(doc, path, "").only(("nodes", "photodiode_position_sigma_m", "construction"))
    pd_sigma = top.number("photodiode_position_sigma_m", 0.0, min=0.0, max=1.0)
    nodes, channels, names = [], {}, set()
    for nf in top.tables("nodes"):
        nf.only(("name", "array", "channel_base", "photodiodes", "body", "prior_cone_deg",
                 "frames", "photodiode_position_sigma_m"))
        name = nf.string("name")
        if "/" in name or name in names:
            raise nf.error("name", f"node names must be unique and contain no '/': {name!r}")
        names.add(name)
        if nf.has("array"):  # a shared photodiode-array file, channels offset by channel_base
            array_path = nf.path_to("array")
            pds = _parse_photodiodes(Fields(read_document(array_path), array_path,
                                            "").only(("photodiodes",)),
                                     nf.integer("channel_base", 0, min=0))
        else:
            pds = _parse_photodiodes(nf, 0)
        if len(pds) < 3:
            raise nf.error("photodiodes", f"a node needs 3 or more photodiodes, has {len(pds)}")
        for i, p in enumerate(pds):
            if "/" in p.name:
                raise nf.error(f"photodiodes[{i}].name", "must not contain '/'")
            if p.channel in channels:
                raise nf.error(f"photodiodes[{i}].channel",
                               f"channel {p.channel} already used by {channels[p.channel]}")
            channels[p.channel] = f"{name}/{p.name}"
        body = nf.get("body")
        if body is not None and not isinstance(body, str):
            raise nf.error("body", "expected a string")
        cone = nf.number("prior_cone_deg", min=1.0, max=180.0) if nf.has("prior_cone_deg") else None
        frames = {}
        if nf.has("frames"):
            ff = nf.table("frames")
            for fname in ff.t:
                fr = ff.table(fname).only(("position", "quat_wxyz"))
                q = fr.vector("quat_wxyz", 4)
                if abs(np.linalg.norm(q) - 1.0) > 1e-3:
                    raise fr.error("quat_wxyz", f"not a unit quaternion (norm {np.linalg.norm(q):.4f})")
                frames[fname] = {"position": fr.vector("position", 3),
                                 "quat_wxyz": q / np.linalg.norm(q)}
        nodes.append(Node(name, pds, body, cone, frames,
                          nf.number("photodiode_position_sigma_m", pd_sigma, min=0.0, max=1.0)))
    construction = {}
    if top.has("construction"):
        cf = top.table("construction").only(CONSTRUCTION_KEYS + ("distances",))
        construction = {k: cf.number(k, min=0.0) for k in CONSTRUCTION_KEYS if cf.has(k)}
        if cf.has("distances"):
            construction["distances"] = _parse_distances(cf, nodes)
    return Rig(nodes, str(path), construction)


def _parse_distances(cf: Fields, nodes: list[Node]) -> list[dict]:
    """[[construction.distances]]: distances between two photodiodes ("node/photodiode") of
    the built rig, measured after assembly, with the measurement's 1 sigma (what the station
    calibration takes its scale from; docs/station-calibration.md).  Both photodiodes in one
    frame: the same node, or nodes on the same body.  Without `distance_m` the reading is
    planned, not taken: the twin takes it off the rig it built, the calibration of a real
    capture goes without it and says so (distance_m None)."""
    where = {f"{n.name}/{p.name}": n for n in nodes for p in n.photodiodes}
    out = []
    for df in cf.tables("distances"):
        df.only(("between", "distance_m", "sigma_m"))
        pair = df.get("between")
        if (not isinstance(pair, list) or len(pair) != 2 or pair[0] == pair[1]
                or not all(isinstance(x, str) and x in where for x in pair)):
            raise df.error("between", "expected two different photodiodes named "
                           f"\"node/photodiode\" of this rig, got {_show(pair)}")
        a, b = where[pair[0]], where[pair[1]]
        if a is not b and (a.body is None or a.body != b.body):
            raise df.error("between", f"{pair[0]} and {pair[1]} are on nodes that do not "
                           "share a body: their distance is not fixed")
        pa, pb = (next(p.position for p in n.photodiodes if f"{n.name}/{p.name}" == x)
                  for n, x in ((a, pair[0]), (b, pair[1])))
        design = float(np.linalg.norm(pb - pa))
        reading = df.number("distance_m", min=1e-6) if df.has("distance_m") else None
        if reading is not None and abs(reading - design) > 0.05 * design:   # mm given as m
            raise df.error("distance_m", f"{reading:g} m is more than 5% off the design's "
                           f"{design:.6g} m between {pair[0]} and {pair[1]} (metres)")
        out.append({"between": list(pair), "distance_m": reading,
                    "sigma_m": df.number("sigma_m", min=0.0, max=1.0)})
    return out


def load_rig(path) -> Rig:
    return parse_rig(read_document(path), path)


# ---------------------------------------------------------------- stations
@dataclass
class Station:
    name: str
    index: int           # flash position in the slot group (0 = first flash)
    pose: StationPose
    calibration: Calibration = field(default_factory=Calibration)
    ootx: dict = field(default_factory=dict)  # id, fw_version, hw_version, ... (OOTX v6)
    fov_phase_deg: tuple[float, float] = (32.0, 156.0)  # laser-on rotor phase (LighthouseRedox)
    # How well the pose is known (1 sigma per axis): the station file's `position_sigma_m` and
    # `orientation_sigma_deg`, 0 = exact.  The estimator's consistency test and covariance use them.
    position_sigma_m: float = 0.0
    orientation_sigma_deg: float = 0.0

    def to_dict(self) -> dict:
        return {"name": self.name, "index": self.index, **self.pose.to_dict(),
                "calibration": self.calibration.to_dict(), "ootx": dict(self.ootx),
                "fov_phase_deg": list(self.fov_phase_deg),
                **({"position_sigma_m": self.position_sigma_m} if self.position_sigma_m else {}),
                **({"orientation_sigma_deg": self.orientation_sigma_deg}
                   if self.orientation_sigma_deg else {})}


# fw_version: bits 15..6 firmware build, bits 5..0 protocol version 6 (OOTX v6; libsurvive
# ootx_decoder.c); build 436 is what both stations of the real capture send.
OOTX_DEFAULTS = {"fw_version": (436 << 6) | 6, "id": 0, "unlock_count": 0, "hw_version": 9,
                 "accel_dir": [0, 0, 127], "mode": 0, "faults": 0}


def _parse_station(sf: Fields, default_index: int) -> Station:
    sf.only(("name", "index", "position", "quat_wxyz", "look_at", "calibration", "ootx",
             "fov_phase_deg", "position_sigma_m", "orientation_sigma_deg", "covariance"))
    if sf.has("covariance"):   # a calibrated pose's (lhtwin calibrate-stations): checked, kept out
        cov = sf.get("covariance")
        if (not isinstance(cov, list) or len(cov) != 6
                or not all(isinstance(r, list) and len(r) == 6 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in r) for r in cov)):
            raise sf.error("covariance", "expected 6 rows of 6 numbers")
    position = sf.vector("position", 3)
    if np.abs(position).max() > limits.ROOM_MAX_M or np.linalg.norm(position) > limits.ROOM_MAX_M:
        raise sf.error("position", f"{np.abs(position).max():.3g} m from the origin: a "
                       f"station lies within {limits.ROOM_MAX_M:g} m (one room; positions are "
                       "in metres)")
    if sf.has("quat_wxyz"):
        q = sf.vector("quat_wxyz", 4)
        if abs(np.linalg.norm(q) - 1.0) > 1e-3:
            raise sf.error("quat_wxyz", f"not a unit quaternion (norm {np.linalg.norm(q):.4f})")
        rotation = quat_to_matrix(q)
    elif sf.has("look_at"):
        try:
            rotation = look_at_rotation(position, sf.vector("look_at", 3))
        except ValueError as e:
            raise sf.error("look_at", str(e)) from None
    else:
        raise sf.error("quat_wxyz", "missing (give quat_wxyz or look_at)")
    cal = Calibration()
    if sf.has("calibration"):
        cf = sf.table("calibration").only(Calibration.FIELDS + ("curve_sign",))
        for k in Calibration.FIELDS:
            setattr(cal, k, cf.vector(k, 2, [0.0, 0.0]))
        # the sign with which this file's curve enters the model (geometry.CURVE_SIGN): +1
        # libsurvive's and the project's, -1 the Crazyflie's; stored in the project's
        sign = cf.number("curve_sign", CURVE_SIGN)
        if sign not in (1.0, -1.0):
            raise cf.error("curve_sign", f"expected 1 or -1, got {sign:g}")
        cal.curve = cal.curve * sign * CURVE_SIGN
    ootx = dict(OOTX_DEFAULTS)
    if sf.has("ootx"):
        of = sf.table("ootx").only(OOTX_DEFAULTS)
        for k, default in OOTX_DEFAULTS.items():
            if k == "accel_dir":
                ootx[k] = [int(v) for v in of.vector(k, 3, default)]
            else:
                ootx[k] = of.integer(k, default, min=0, max=0xFFFFFFFF)
    fov = tuple(sf.vector("fov_phase_deg", 2, [32.0, 156.0]))
    if not 0 <= fov[0] < fov[1] <= 180:
        raise sf.error("fov_phase_deg", f"expected 0 <= start < end <= 180, got {list(fov)}")
    return Station(sf.string("name"), sf.integer("index", default_index, min=0, max=7),
                   StationPose(position, rotation), cal, ootx, fov,
                   sf.number("position_sigma_m", 0.0, min=0.0, max=100.0),
                   sf.number("orientation_sigma_deg", 0.0, min=0.0, max=180.0))


def parse_stations(doc: dict, path) -> list[Station]:
    stations = [_parse_station(sf, i) for i, sf in enumerate(Fields(doc, path, "").tables("stations"))]
    for attr in ("name", "index"):
        seen = [getattr(s, attr) for s in stations]
        if len(set(seen)) != len(seen):
            raise InputError(path, f"stations.{attr}", f"must be unique, got {seen}")
    return sorted(stations, key=lambda s: s.index)


def load_stations(path) -> list[Station]:
    return parse_stations(read_document(path), path)


def stations_to_dict(stations: list[Station], extra: dict | None = None) -> dict:
    """The station file's document; extra: name -> more keys for that station (e.g. the
    calibrated pose's position_sigma_m, orientation_sigma_deg, covariance)."""
    return {"stations": [{**s.to_dict(), **(extra or {}).get(s.name, {})} for s in stations]}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def write_stations(path, stations: list[Station], extra: dict | None = None) -> None:
    """A station file load_stations reads back: JSON for a .json path, else TOML."""
    doc = stations_to_dict(stations, extra)
    path = Path(path)
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        return
    lines = []
    for st in doc["stations"]:
        lines.append("[[stations]]")
        tables = {k: v for k, v in st.items() if isinstance(v, dict)}
        lines += [f"{k} = {_toml_value(v)}" for k, v in st.items() if not isinstance(v, dict)]
        for name, t in tables.items():
            lines.append(f"\n[stations.{name}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in t.items()]
        lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


# ---------------------------------------------------------------- the tools' sidecars
def read_sidecar(path) -> dict:
    """A .meta.json (or .stations_true.json) the tools write beside their outputs, its shared
    keys type- and range-checked: rig (table), stations (array), angle_noise_sigma_rad (null
    or within limits), angles (a path), calibration_correction (bool), ootx (station index ->
    null or the decoded calibration, 2 numbers per field).

    Raises InputError naming the sidecar and the key."""
    doc = read_document(path)
    f = Fields(doc, path, "")
    if f.has("rig"):
        f.table("rig")
    if doc.get("stations") is not None and not isinstance(doc["stations"], list):
        raise f.error("stations", "expected an array (or null)")
    if doc.get("angle_noise_sigma_rad") is not None:
        f.number("angle_noise_sigma_rad", min=0.0, max=limits.ANGLE_SIGMA_MAX_RAD)
    if doc.get("angles") is not None:
        f.string("angles")
    if f.has("calibration_correction"):
        f.boolean("calibration_correction", True)
    if doc.get("ootx") is not None:
        of = f.table("ootx")
        for key, value in of.t.items():
            if not key.isdigit() or int(key) > limits.STATION_INDEX_MAX:
                raise of.error(key, "expected a station index 0..7")
            if value is not None:
                sf = of.table(key)
                for name in Calibration.FIELDS:
                    sf.vector(name, 2)
    return doc


def stations_to_toml(stations: list[Station], comment: str = "") -> str:
    """A station file (the format load_stations reads) holding these stations exactly:
    position, orientation as quat_wxyz, calibration, OOTX fields and laser-on phase."""
    def vec(v):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    lines = [f"# {c}" if c else "#" for c in comment.splitlines()] if comment else []
    for st in stations:
        d = st.to_dict()
        lines += ["", "[[stations]]", f"name = {json.dumps(st.name)}", f"index = {st.index}",
                  f"position = {vec(d['position'])}", f"quat_wxyz = {vec(d['quat_wxyz'])}",
                  f"fov_phase_deg = {vec(st.fov_phase_deg)}"]
        lines += [f"{k} = {float(d[k])!r}" for k in ("position_sigma_m", "orientation_sigma_deg")
                  if k in d]
        lines += ["", "[stations.calibration]"]
        lines += [f"{k} = {vec(v)}" for k, v in d["calibration"].items()]
        lines += ["", "[stations.ootx]"]
        for k, v in st.ootx.items():
            if k in OOTX_DEFAULTS:
                lines.append(f"{k} = [{', '.join(str(int(x)) for x in v)}]" if k == "accel_dir"
                             else f"{k} = {int(v)}")
    return "\n".join(lines).lstrip("\n") + "\n"


# ---------------------------------------------------------------- the twin's error sources
@dataclass
class Optics:
    beam_width_m: float = 0.005           # laser fan thickness at the photodiode
    acceptance_half_angle_deg: float = 65.0  # VBP104S angle of half sensitivity (datasheet)
    sweep_width_min_s: float = 3e-6
    sweep_width_max_s: float = 40e-6
    sync_delay_max_s: float = 3e-6        # a weak sync copy starts this much later (real data)
    sync_width_short_s: float = 0.5e-6    # real syncs fall just below the nominal length


@dataclass
class Noise:
    """What --ideal turns off.  Figures and sources in docs/lighthouse-v1.md."""

    sweep_angle_sigma_rad: float = 65e-6       # Yates 2015: ~65 urad repeatability, 1 sigma
    sync_jitter_s: float = 20e-9
    station_position_sigma_m: float = 0.01      # surveyed vs true station position
    station_orientation_sigma_deg: float = 0.5
    photodiode_position_sigma_m: float = 0.0002  # PCB placement tolerance
    jig_position_sigma_m: float = 0.002          # jig fabrication tolerance (paper, V.A)
    jig_angle_sigma_deg: float = 0.3
    calibration: bool = True                    # stations' calibration errors applied
    # The receiver's own crystal error: its capture timer runs at (1 + ppm 1e-6) times the
    # nominal rate, while the stations' rotors keep theirs.  A plain crystal is specified to
    # +-20..50 ppm (e.g. Abracon ABM8: +-20 ppm at 25 C); the real headset capture's clock
    # runs -6.85 ppm against its stations (the decoder's Decoder.rate_ppm; firmware/DECODER.md
    # "Clock rate").  Signed: a slow crystal is negative.
    receiver_clock_ppm: float = 20.0
    # how each node (a photodiode array) sits on its body: a rigid offset and tilt of the
    # whole array, e.g. the two arrays of a calibration bar (scenes/rigs/calibration_bar.toml)
    node_mount_position_sigma_m: float = 0.0
    node_mount_angle_sigma_deg: float = 0.0
    # the error of the user's measurement of the built rig: the twin reads each distance a rig
    # declares ([[construction.distances]]) off the true rig with this error (1 sigma, m)
    rig_measurement_sigma_m: float = 0.0

    SIGNED = ("receiver_clock_ppm",)

    @staticmethod
    def ideal() -> "Noise":
        return Noise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0.0)


@dataclass
class JigPose:
    name: str
    x_steps: int
    y_steps: int
    gamma_deg: float


@dataclass
class Jig:
    node: str
    origin: np.ndarray      # world position of step (0, 0)
    z_m: float
    alpha_deg: float
    beta_deg: float
    x_step_m: float
    y_step_m: float
    poses: dict[str, JigPose]

    def pose_xyz(self, p: JigPose) -> np.ndarray:
        return self.origin + np.array([p.x_steps * self.x_step_m, p.y_steps * self.y_step_m, 0.0]) \
            + np.array([0.0, 0.0, self.z_m])


@dataclass
class Scene:
    path: Path
    name: str
    mjcf: Path
    rig: Rig
    stations: list[Station]
    optics: Optics
    noise: Noise
    jig: Jig | None = None
    motion: Path | None = None


def _fill(obj, f: Fields):
    for k, v in vars(obj).items():
        if isinstance(v, bool):
            setattr(obj, k, f.boolean(k, v))
        else:
            hi = limits.TWIN_MAX.get(k)
            lo = (-hi if hi is not None else None) if k in getattr(obj, "SIGNED", ()) else 0.0
            setattr(obj, k, f.number(k, v, min=lo, max=hi))
    unknown = set(f.t) - set(vars(obj))
    if unknown:
        raise f.error(sorted(unknown)[0], f"unknown key (known: {', '.join(vars(obj))})")
    return obj


def override(obj, table, path, prefix: str):
    """A copy of a Noise or Optics with the values of `table` (a TOML table naming its fields,
    e.g. a validation case's [case.noise]).  Raises InputError (file, field) for an unknown
    key or a bad value."""
    import copy
    return _fill(copy.deepcopy(obj), Fields(table, path, prefix))


def load_scene(path) -> Scene:
    path = Path(path)
    top = Fields(read_document(path), path, "")
    sc = top.table("scene")
    mjcf = sc.path_to("mjcf")
    if not mjcf.is_file():
        raise sc.error("mjcf", f"file not found: {mjcf}")
    rig = load_rig(sc.path_to("rig"))
    stations = load_stations(sc.path_to("stations"))
    jig = None
    if top.has("jig"):
        jf = top.table("jig")
        node = jf.string("node")
        if node not in [n.name for n in rig.nodes]:
            raise jf.error("node", f"no node {node!r} in the rig")
        poses = {}
        pf = jf.table("poses")
        for name in pf.t:
            p = pf.table(name)
            poses[name] = JigPose(name, p.integer("x_steps", min=-1000, max=1000),
                                  p.integer("y_steps", min=-1000, max=1000),
                                  p.number("gamma_deg"))
        if not poses:
            raise jf.error("poses", "no poses")
        room = dict(min=-limits.ROOM_MAX_M, max=limits.ROOM_MAX_M)
        origin = jf.vector("origin", 3, [0.0, 0.0, 0.0])
        if np.abs(origin).max() > limits.ROOM_MAX_M:
            raise jf.error("origin", f"outside the room (|x|, |y|, |z| <= {limits.ROOM_MAX_M:g} m)")
        jig = Jig(node, origin, jf.number("z_m", **room),
                  jf.number("alpha_deg", 0.0), jf.number("beta_deg", 0.0),
                  jf.number("x_step_m", 0.05, min=1e-3, max=1.0), jf.number("y_step_m", 0.10, min=1e-3, max=1.0),
                  poses)
    motion = sc.path_to("motion") if sc.has("motion") else None
    return Scene(path, sc.string("name", path.stem), mjcf, rig, stations,
                 _fill(Optics(), top.table("optics", {})), _fill(Noise(), top.table("noise", {})),
                 jig, motion)

"""The placement problem file (TOML; format in docs/placement.md, examples in scenes/placement/).

    problem = load_problem("scenes/placement/room_2stations.toml")

Every field is checked; an unknown key or a bad value raises InputError naming the file and
the field.  Paths are relative to the problem file; a motion is a file or a name in
scenes/motions.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lighthouse.config import Fields, read_document
from lighthouse.errors import InputError

MOUNT_KINDS = ("wall", "tripod")
OPTIMISERS = ("cmaes", "de")


@dataclass(frozen=True)
class MotionSpec:
    path: Path
    seconds: float | None          # None: the motion's duration
    weight: float = 1.0            # its share of the score's coverage term


@dataclass(frozen=True)
class Box:
    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    def depth(self, p: np.ndarray) -> np.ndarray:
        """(..., 3) points -> how deep inside the box each lies (0 outside), m."""
        lo, hi = np.asarray(self.min_m), np.asarray(self.max_m)
        return np.clip(np.min(np.minimum(p - lo, hi - p), axis=-1), 0.0, None)

    @property
    def centre(self) -> np.ndarray:
        return (np.asarray(self.min_m) + np.asarray(self.max_m)) / 2


@dataclass(frozen=True)
class Wall:
    start_m: tuple[float, float]   # floor-plan segment (x, y) a station can hang on
    end_m: tuple[float, float]


@dataclass(frozen=True)
class Mount:
    kind: str                      # "wall" or "tripod"
    height_m: tuple[float, float]
    tilt_deg: tuple[float, float]  # boresight below the horizontal
    yaw_range_deg: float           # boresight heading within +- this of the volume's centre
    wall_offset_m: float           # a wall station's centre this far from the wall


@dataclass(frozen=True)
class Weights:
    """score = determinable * coverage - blind * b / (b + blind_ref_s)
               - position * p / (p + position_ref_mm) - orientation * o / (o + orientation_ref_deg)
    coverage: the motions' determinable fractions, averaged with the motions' weights; b:
    longest undeterminable interval of any node (s); p, o: 95th percentile position and
    orientation CRLB over the determinable node-samples (mm, deg)."""
    determinable: float = 4.0
    blind: float = 0.25
    blind_ref_s: float = 0.5
    position: float = 0.25
    position_ref_mm: float = 2.0
    orientation: float = 0.1
    orientation_ref_deg: float = 0.5

    @property
    def total(self) -> float:
        return self.determinable + self.blind + self.position + self.orientation


@dataclass(frozen=True)
class Search:
    optimiser: str = "de"
    population: int = 16
    sigma0: float = 0.2            # CMA-ES initial step, in units of each parameter's range


@dataclass(frozen=True)
class Problem:
    path: Path
    digest: str                    # sha1 of the file: workers cache their evaluator by it
    scene: Path
    n_stations: int
    sample_hz: float
    motions: tuple[MotionSpec, ...]
    room: Box
    walls: tuple[Wall, ...]
    keep_out: tuple[Box, ...]
    volume: Box
    mount: Mount
    weights: Weights
    search: Search


def _known(f: Fields, keys: set[str]) -> None:
    unknown = sorted(set(f.t) - keys)
    if unknown:
        raise f.error(unknown[0], f"unknown key (known: {', '.join(sorted(keys))})")


def _range(f: Fields, key: str, default, lo: float, hi: float) -> tuple[float, float]:
    v = f.vector(key, 2, default)
    if not (lo <= v[0] <= v[1] <= hi):
        raise f.error(key, f"expected [min, max] with {lo:g} <= min <= max <= {hi:g}, "
                           f"got {list(v)}")
    return float(v[0]), float(v[1])


def _box(f: Fields, extra: set[str] = frozenset()) -> Box:
    _known(f, {"min_m", "max_m"} | set(extra))
    lo, hi = f.vector("min_m", 3), f.vector("max_m", 3)
    if not np.all(lo < hi):
        raise f.error("max_m", f"must exceed min_m in every axis, got {list(lo)} .. {list(hi)}")
    return Box(tuple(map(float, lo)), tuple(map(float, hi)))


def box_walls(room: Box) -> tuple[Wall, ...]:
    """The four walls of a box room, counter-clockwise seen from above."""
    (x0, y0, _), (x1, y1, _) = room.min_m, room.max_m
    c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return tuple(Wall(c[i], c[(i + 1) % 4]) for i in range(4))


def load_problem(path) -> Problem:
    """Reads and checks a placement problem; raises InputError naming the file and field."""
    from twin.motion import resolve_motion

    path = Path(path)
    text_doc = read_document(path)
    top = Fields(text_doc, path, "")
    _known(top, {"problem", "motions", "room", "volume", "mount", "weights", "search"})
    pf = top.table("problem")
    _known(pf, {"scene", "stations", "sample_hz"})
    scene = pf.path_to("scene")
    if not scene.is_file():
        raise pf.error("scene", f"file not found: {scene}")
    n_st = pf.integer("stations", min=1, max=4)
    sample_hz = pf.number("sample_hz", 10.0, min=0.5, max=120.0)

    motions = []
    for mf in top.tables("motions"):
        _known(mf, {"motion", "seconds", "weight"})
        name = mf.string("motion")
        cand = Path(path).parent / name
        try:
            mpath = resolve_motion(cand if cand.is_file() else name)
        except InputError as e:
            raise mf.error("motion", e.message) from None
        seconds = mf.number("seconds", min=0.1) if mf.has("seconds") else None
        motions.append(MotionSpec(Path(mpath).resolve(), seconds,
                                  mf.number("weight", 1.0, min=0.0)))

    rf = top.table("room")
    room = _box(rf, {"walls", "keep_out"})
    if rf.has("walls"):
        walls = []
        for wf in rf.tables("walls"):
            _known(wf, {"start_m", "end_m"})
            a, b = wf.vector("start_m", 2), wf.vector("end_m", 2)
            if np.linalg.norm(b - a) < 0.1:
                raise wf.error("end_m", "a wall must be at least 0.1 m long")
            walls.append(Wall(tuple(map(float, a)), tuple(map(float, b))))
        walls = tuple(walls)
    else:
        walls = box_walls(room)
    keep_out = tuple(_box(kf) for kf in rf.tables("keep_out")) if rf.has("keep_out") else ()

    volume = _box(top.table("volume"))

    mf = top.table("mount", {})
    _known(mf, {"kind", "height_m", "tilt_deg", "yaw_range_deg", "wall_offset_m"})
    kind = mf.string("kind", "wall")
    if kind not in MOUNT_KINDS:
        raise mf.error("kind", f"expected one of {', '.join(MOUNT_KINDS)}, got {kind!r}")
    height = _range(mf, "height_m", [1.5, 2.8], room.min_m[2], room.max_m[2])
    mount = Mount(kind, height, _range(mf, "tilt_deg", [15.0, 50.0], -30.0, 89.0),
                  mf.number("yaw_range_deg", 60.0, min=0.0, max=180.0),
                  mf.number("wall_offset_m", 0.1, min=0.0, max=1.0))

    wf = top.table("weights", {})
    defaults = Weights()
    _known(wf, set(vars(defaults)))
    weights = Weights(**{k: wf.number(k, v, min=0.0) for k, v in vars(defaults).items()})
    for k in ("blind_ref_s", "position_ref_mm", "orientation_ref_deg"):
        if getattr(weights, k) <= 0:
            raise wf.error(k, "must be > 0")

    sf = top.table("search", {})
    _known(sf, {"optimiser", "population", "sigma0"})
    opt = sf.string("optimiser", "de")
    if opt not in OPTIMISERS:
        raise sf.error("optimiser", f"expected one of {', '.join(OPTIMISERS)}, got {opt!r}")
    search = Search(opt, sf.integer("population", 16, min=4, max=1000),
                    sf.number("sigma0", 0.2, min=1e-3, max=1.0))

    digest = hashlib.sha1(path.read_bytes()).hexdigest()
    return Problem(path.resolve(), digest, scene, n_st, sample_hz, tuple(motions), room, walls,
                   keep_out, volume, mount, weights, search)

"""Search parameters <-> station poses under the mounting constraints, and the guideline.

Each station has its own parameters, every one in [0, 1] (the optimisers work in the unit
cube):
- wall mount: [along the mountable walls, height, heading, tilt]: the station hangs
  wall_offset_m in front of the walls (the side of the capture volume's centre);
- tripod: [x, y, height, heading, tilt] anywhere in the room's floor plan, wall_offset_m clear
  of the walls.
Heading: the boresight's bearing to the capture volume's centre plus up to +-yaw_range_deg;
tilt: the boresight below the horizontal, in tilt_deg; no roll (a station stands upright).
A station inside a keep-out box makes the layout infeasible: `decode` returns how deep (m).

The guideline (the usual advice for Lighthouse rooms: stations in opposite corners, about
2 m high, tilted 30 to 45 degrees down, facing the middle of the play area; e.g. HTC's Vive
setup guide and Valve's "base station placement" notes): `guideline` puts the stations at
corners of the walls, spread as far apart as they go (2: a diagonal pair, 4: all four), 2 m
high within the height range, facing the volume's centre with the tilt that aims at it,
clipped to 30..45 degrees and to the tilt range.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from lighthouse.config import Station
from lighthouse.geometry import StationPose, look_at_rotation

from .problem import Problem

GUIDELINE_HEIGHT_M = 2.0
GUIDELINE_TILT_DEG = (30.0, 45.0)


def params_per_station(problem: Problem) -> int:
    return 4 if problem.mount.kind == "wall" else 5


def n_params(problem: Problem) -> int:
    return params_per_station(problem) * problem.n_stations


def _walls(problem: Problem):
    """(starts (W, 2), unit directions (W, 2), lengths (W,), inward normals (W, 2))."""
    a = np.array([w.start_m for w in problem.walls], float)
    b = np.array([w.end_m for w in problem.walls], float)
    d = b - a
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    c = problem.volume.centre[:2]
    side = np.einsum("wi,wi->w", c - a, n)
    n = n * np.where(side >= 0, 1.0, -1.0)[:, None]
    return a, u, length, n


def _clip_plan(problem: Problem, xy: np.ndarray) -> np.ndarray:
    off = problem.mount.wall_offset_m
    lo = np.asarray(problem.room.min_m[:2]) + off
    hi = np.asarray(problem.room.max_m[:2]) - off
    return np.clip(xy, lo, np.maximum(lo, hi))


def _orientation(position, yaw, tilt):
    f = np.array([np.cos(tilt) * np.cos(yaw), np.cos(tilt) * np.sin(yaw), -np.sin(tilt)])
    return look_at_rotation(position, position + f)


def _bearing(problem: Problem, xy) -> float:
    d = problem.volume.centre[:2] - np.asarray(xy)
    return float(np.arctan2(d[1], d[0]))


def decode(problem: Problem, x, templates: list[Station]) -> tuple[list[Station], float]:
    """Unit-cube parameters -> (stations, keep-out depth summed over stations; 0: feasible).
    templates: the stations whose name, index, calibration, OOTX and laser phase the layout
    keeps (the scene's first n_stations)."""
    m = problem.mount
    x = np.clip(np.asarray(x, float), 0.0, 1.0).reshape(problem.n_stations, -1)
    out, depth = [], 0.0
    if m.kind == "wall":
        a, u, length, nrm = _walls(problem)
        ends = np.cumsum(length)
    for k, (tpl, v) in enumerate(zip(templates, x)):
        if m.kind == "wall":
            s = v[0] * ends[-1]
            w = min(int(np.searchsorted(ends, s, side="right")), len(ends) - 1)
            t = s - (ends[w] - length[w])
            xy = _clip_plan(problem, a[w] + t * u[w] + m.wall_offset_m * nrm[w])
            h, yv, tv = v[1:]
        else:
            lo = np.asarray(problem.room.min_m[:2]) + m.wall_offset_m
            hi = np.asarray(problem.room.max_m[:2]) - m.wall_offset_m
            xy = lo + v[:2] * (hi - lo)
            h, yv, tv = v[2:]
        z = m.height_m[0] + h * (m.height_m[1] - m.height_m[0])
        pos = np.array([xy[0], xy[1], z])
        yaw = _bearing(problem, xy) + np.radians((2 * yv - 1) * m.yaw_range_deg)
        tilt = np.radians(m.tilt_deg[0] + tv * (m.tilt_deg[1] - m.tilt_deg[0]))
        out.append(replace(tpl, pose=StationPose(pos, _orientation(pos, yaw, tilt))))
        depth += float(sum(b.depth(pos) for b in problem.keep_out))
    return out, depth


def yaw_tilt_deg(station: Station) -> tuple[float, float]:
    """(heading of the boresight, degrees below the horizontal) of a station."""
    f = station.pose.rotation.as_matrix()[:, 0]
    return (float(np.degrees(np.arctan2(f[1], f[0]))),
            float(np.degrees(np.arcsin(np.clip(-f[2], -1, 1)))))


def encode(problem: Problem, stations: list[Station]) -> np.ndarray:
    """The unit-cube parameters nearest to the given stations (the search's start)."""
    m = problem.mount
    rows = []
    if m.kind == "wall":
        a, u, length, nrm = _walls(problem)
        starts = np.cumsum(length) - length
    for st in stations:
        p = st.pose.position
        yaw, tilt = np.radians(yaw_tilt_deg(st))
        d = (yaw - _bearing(problem, p[:2]) + np.pi) % (2 * np.pi) - np.pi
        yv = 0.5 + np.degrees(d) / (2 * m.yaw_range_deg) if m.yaw_range_deg > 0 else 0.5
        span = m.tilt_deg[1] - m.tilt_deg[0]
        tv = (np.degrees(tilt) - m.tilt_deg[0]) / span if span > 0 else 0.5
        hs = m.height_m[1] - m.height_m[0]
        h = (p[2] - m.height_m[0]) / hs if hs > 0 else 0.5
        if m.kind == "wall":
            t = np.clip(np.einsum("wi,wi->w", p[:2] - a, u), 0, length)
            dist = np.linalg.norm(a + t[:, None] * u - p[:2], axis=1)
            w = int(np.argmin(dist))
            rows.append([(starts[w] + t[w]) / length.sum(), h, yv, tv])
        else:
            lo = np.asarray(problem.room.min_m[:2]) + m.wall_offset_m
            hi = np.asarray(problem.room.max_m[:2]) - m.wall_offset_m
            xy = (p[:2] - lo) / np.maximum(hi - lo, 1e-9)
            rows.append([xy[0], xy[1], h, yv, tv])
    return np.clip(np.array(rows, float), 0.0, 1.0).reshape(-1)


def guideline(problem: Problem, templates: list[Station]) -> list[Station]:
    """The usual advice as a layout (module docstring)."""
    m = problem.mount
    corners = []
    for w in problem.walls:
        for c in (w.start_m, w.end_m):
            if not any(np.allclose(c, q) for q in corners):
                corners.append(np.asarray(c, float))
    picked = [0]
    while len(picked) < min(problem.n_stations, len(corners)):
        dmin = [min(np.linalg.norm(corners[i] - corners[j]) for j in picked)
                if i not in picked else -1.0 for i in range(len(corners))]
        picked.append(int(np.argmax(dmin)))
    while len(picked) < problem.n_stations:          # more stations than corners: reuse
        picked.append(picked[len(picked) % len(corners)])
    centre = problem.volume.centre
    z = float(np.clip(GUIDELINE_HEIGHT_M, *m.height_m))
    lo_t = max(GUIDELINE_TILT_DEG[0], m.tilt_deg[0])
    hi_t = max(lo_t, min(GUIDELINE_TILT_DEG[1], m.tilt_deg[1]))
    out = []
    for tpl, i in zip(templates, picked):
        c = corners[i]
        inward = np.sign(centre[:2] - c) * m.wall_offset_m
        xy = _clip_plan(problem, c + inward)
        pos = np.array([xy[0], xy[1], z])
        aim = np.degrees(np.arctan2(z - centre[2], np.linalg.norm(centre[:2] - xy)))
        tilt = np.radians(np.clip(aim, lo_t, hi_t))
        out.append(replace(tpl, pose=StationPose(pos, _orientation(pos, _bearing(problem, xy),
                                                                    tilt))))
    return out

"""When each sweeping fan crosses each photodiode.

Rotor phase is 0 at the sweeping station's own flash, angle = phase - 90 deg, so the fan
points at angle a at t = t_flash + (a + pi/2) / omega (design.md "Sweep timing").  The
photodiode moves during the slot: its position is interpolated linearly between the slot's
start and end samples and angle(t) = rotor angle(t) is solved by fixed-point iteration
(contraction |d angle/dt| / omega: < 1e-2 for a limb at 5 m/s, 2 m away; 3 iterations leave
< 1 ns).  The angle is the station's *measured* angle (its calibration, geometry.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lighthouse.config import Station
from lighthouse.geometry import SLOT_S, measured_angles

from .schedule import OMEGA, Schedule, rotor_angle_time

ITERATIONS = 3


@dataclass
class Crossings:
    t: np.ndarray        # (n, P) fan-crossing time of the slot's sweeping station (s)
    angle: np.ndarray    # (n, P) measured angle at the crossing (rad)
    u: np.ndarray        # (n, P) crossing as a fraction of the slot (0 = slot start)
    pd_world: np.ndarray  # (n, P, 3) photodiode at the crossing


def crossings(sched: Schedule, stations: dict[int, Station], pd_start: np.ndarray,
              pd_end: np.ndarray, iterations: int = ITERATIONS) -> Crossings:
    """pd_start/pd_end: (n, P, 3) photodiodes at each slot's start and end (or (1, P, 3) for
    a static scene).  stations: index -> true station, for every sweeper in the schedule
    that is present (slots of absent sweepers come back NaN)."""
    n, P = len(sched), pd_start.shape[1]
    t_out, a_out = np.full((n, P), np.nan), np.full((n, P), np.nan)
    u_out, p_out = np.full((n, P), np.nan), np.full((n, P, 3), np.nan)
    static = pd_start.shape[0] == 1 and n != 1
    moving = not static and not np.array_equal(pd_start, pd_end)
    for s, st in stations.items():
        for r in (0, 1):
            rows = np.nonzero((sched.sweeper == s) & (sched.rotor == r))[0]
            if not len(rows):
                continue
            t_flash = sched.t_flash[rows, s][:, None]
            t_slot = sched.t_start[rows][:, None]
            p0 = pd_start[0][None] if static else pd_start[rows]
            p1 = pd_end[0][None] if static else pd_end[rows]
            a = measured_angles(st.pose.to_station(p0), st.calibration)[..., r]
            t = rotor_angle_time(t_flash, a)
            u = (t - t_slot) / SLOT_S
            p = np.broadcast_to(p0, (len(rows), P, 3))
            if moving:
                for _ in range(iterations):
                    u = np.clip((t - t_slot) / SLOT_S, 0.0, 1.0)
                    p = p0 + u[..., None] * (p1 - p0)
                    a = measured_angles(st.pose.to_station(p), st.calibration)[..., r]
                    t = rotor_angle_time(t_flash, a)
                u = (t - t_slot) / SLOT_S
            t_out[rows] = np.broadcast_to(t, (len(rows), P))
            a_out[rows] = np.broadcast_to(a, (len(rows), P))
            u_out[rows] = np.broadcast_to(u, (len(rows), P))
            p_out[rows] = p
    return Crossings(t_out, a_out, u_out, p_out)


def angle_noise_s(sigma_rad: float) -> float:
    """Angle noise as crossing-time noise."""
    return sigma_rad / OMEGA

"""The base stations' slot pattern: which station sweeps with which rotor, and its flashes.

design.md "Slots": 120 slots a second; in slot k of a cycle (k = 0..2S-1, S stations)
station k // 2 sweeps with rotor k % 2.  Every station flashes in every slot, station s at
s * 20000 / 48 MHz after station 0; every flash carries the sweeping rotor's axis bit, all
but the sweeping station's carry skip = 1, and each carries one OOTX bit of its station.
With one station (V1 mode A) the cycle is two slots and skip is always 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lighthouse.geometry import FLASH_SPACING_S, ROTOR_PERIOD_S, SLOT_S

# Sync length code (lighthouse-v1.md "Timing"): nominal length in 48 MHz ticks.
PROTOCOL_TICK_HZ = 48e6
SYNC_BASE_TICKS, SYNC_AXIS_TICKS, SYNC_DATA_TICKS, SYNC_SKIP_TICKS = 3000, 500, 1000, 2000
OMEGA = 2.0 * np.pi / ROTOR_PERIOD_S  # rotor angular speed, rad/s


def sync_code(axis, data, skip):
    """The 3-bit code, bit 0 axis, bit 1 data, bit 2 skip (the decoder's bins)."""
    return np.asarray(axis, int) | (np.asarray(data, int) << 1) | (np.asarray(skip, int) << 2)


def sync_nominal_s(code) -> np.ndarray:
    """Nominal flash length of a code: 62.5 us + 10.4 us axis + 20.8 us data + 41.7 us skip."""
    code = np.asarray(code, int)
    ticks = (SYNC_BASE_TICKS + SYNC_AXIS_TICKS * (code & 1) + SYNC_DATA_TICKS * ((code >> 1) & 1)
             + SYNC_SKIP_TICKS * ((code >> 2) & 1))
    return ticks / PROTOCOL_TICK_HZ


def rotor_angle_time(t_flash, angle):
    """Time at which a rotor whose phase is 0 at t_flash points at `angle` (rad)."""
    return t_flash + (np.asarray(angle) + np.pi / 2) / OMEGA


@dataclass
class Schedule:
    n_stations: int         # S: stations in the slot pattern
    slot: np.ndarray        # (n,) global slot number g, slot starts at g * SLOT_S
    t_start: np.ndarray     # (n,) station 0's flash time (s)
    sweeper: np.ndarray     # (n,) index of the sweeping station
    rotor: np.ndarray       # (n,) sweeping rotor (= every flash's axis bit)
    t_flash: np.ndarray     # (n, S) flash time of each station (s)
    skip: np.ndarray        # (n, S) bool
    data: np.ndarray        # (n, S) OOTX bit of each station's flash
    code: np.ndarray        # (n, S) sync code

    def __len__(self) -> int:
        return len(self.slot)


def make_schedule(n_stations: int, t0: float, seconds: float,
                  ootx_bits: list[np.ndarray] | None = None) -> Schedule:
    """Slots whose start lies in [t0, t0 + seconds).  ootx_bits[s] is station s's repeating
    bit stream; bit g mod len goes with its flash in global slot g."""
    if not 1 <= n_stations <= 4:
        raise ValueError(f"1..4 stations supported, got {n_stations}")
    g0 = int(np.ceil(t0 / SLOT_S - 1e-9))
    g1 = int(np.ceil((t0 + seconds) / SLOT_S - 1e-9))
    g = np.arange(g0, max(g0, g1), dtype=np.int64)
    k = g % (2 * n_stations)
    sweeper, rotor = k // 2, k % 2
    st = np.arange(n_stations)
    t_start = g * SLOT_S
    t_flash = t_start[:, None] + st[None, :] * FLASH_SPACING_S
    skip = (st[None, :] != sweeper[:, None]) if n_stations > 1 else np.zeros((len(g), 1), bool)
    data = np.zeros((len(g), n_stations), dtype=np.int64)
    if ootx_bits is not None:
        for s, bits in enumerate(ootx_bits):
            if bits is not None and len(bits):
                data[:, s] = np.asarray(bits)[g % len(bits)]
    code = sync_code(rotor[:, None], data, skip)
    return Schedule(n_stations, g, t_start, sweeper, rotor, t_flash, skip, data, code)

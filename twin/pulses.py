"""Pulses as the board records them: edges on the capture timer, one record per pulse.

The capture timer latches the counter at each edge:
tick = counter_start + floor(t * tick_hz * (1 + clock_ppm 1e-6)) modulo 2**counter_bits, the
board's crystal off by clock_ppm (config.Noise.receiver_clock_ppm) while t is the stations'
time.  A channel is one digital line, so pulses that overlap on a channel
become one record (first rise, last fall).  The ISR writes a record at the falling edge:
records are in falling-edge order (ties: lower channel first).  A width beyond the board's
maximum saturates and is flagged.
"""
from __future__ import annotations

import numpy as np

from .board import PULSE_DTYPE, Board
from .faults import F_MERGED, F_REORDERED, F_SATURATED, bounded_shuffle

KINDS = ("sync", "sweep", "reflection", "noise", "ambient")
K_SYNC, K_SWEEP, K_REFLECTION, K_NOISE, K_AMBIENT = range(5)

TRUTH_DTYPE = np.dtype([
    ("kind", "u1"),        # index into KINDS
    ("station", "i1"),     # station index, -1 where it does not apply
    ("rotor", "i1"),       # sweeping rotor (sync: the slot's axis bit), -1 where it does not apply
    ("node", "i2"),        # index into the rig's nodes
    ("photodiode", "i2"),  # index into that node's photodiodes
    ("channel", "u1"),
    ("fault", "u1"),       # twin.faults.F_* bits
    ("code", "i1"),        # sync: the 3-bit code sent; -1 otherwise
    ("t_true", "f8"),      # sync: the flash's true time; sweep/reflection: the true
                           # (noise-free) fan crossing; noise/ambient: the rising edge (s)
    ("t_rise", "f8"),      # the simulated edges before quantisation (s)
    ("t_fall", "f8"),
    ("rise_ticks", "i8"),  # the capture counter at the edges, not wrapped
    ("fall_ticks", "i8"),
])


def empty_events(n: int = 0) -> np.ndarray:
    ev = np.zeros(n, TRUTH_DTYPE)
    ev["station"] = ev["rotor"] = ev["code"] = -1
    return ev


def quantise(t: np.ndarray, board: Board, counter_start: int, clock_ppm: float = 0.0) -> np.ndarray:
    rate = board.tick_hz * (1.0 + clock_ppm * 1e-6)
    return counter_start + np.floor(np.asarray(t) * rate).astype(np.int64)


def _merge_overlaps(ev: np.ndarray) -> np.ndarray:
    """Overlapping (or touching) pulses on one channel -> one pulse: first rise, last fall,
    the truth of the earliest-rising member, flagged F_MERGED."""
    if len(ev) < 2:
        return ev
    order = np.lexsort((ev["rise_ticks"], ev["channel"]))
    ev = ev[order]
    span = int(ev["fall_ticks"].max() - ev["rise_ticks"].min()) + 2
    off = ev["channel"].astype(np.int64) * span  # channels far apart on one time line
    rise, fall = ev["rise_ticks"] - ev["rise_ticks"].min() + off, \
        ev["fall_ticks"] - ev["rise_ticks"].min() + off
    reach = np.maximum.accumulate(fall)
    new_group = np.ones(len(ev), bool)
    new_group[1:] = rise[1:] > reach[:-1]
    if new_group.all():
        return ev
    group = np.cumsum(new_group) - 1
    first = np.nonzero(new_group)[0]
    out = ev[first].copy()
    out["fall_ticks"] = np.maximum.reduceat(ev["fall_ticks"], first)
    out["t_fall"] = np.maximum.reduceat(ev["t_fall"], first)
    sizes = np.bincount(group)
    out["fault"][sizes > 1] |= F_MERGED
    return out


def build_records(ev: np.ndarray, board: Board, counter_start: int = 0,
                  shuffle_window: int = 0, rng=None,
                  clock_ppm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Pulse events (TRUTH_DTYPE with t_rise/t_fall set) -> (records, truth), same order.
    clock_ppm: the board's crystal error (module docstring)."""
    ev = ev.copy()
    ev["rise_ticks"] = quantise(ev["t_rise"], board, counter_start, clock_ppm)
    ev["fall_ticks"] = np.maximum(quantise(ev["t_fall"], board, counter_start, clock_ppm),
                                  ev["rise_ticks"])
    ev = _merge_overlaps(ev)
    ev = ev[np.lexsort((ev["channel"], ev["fall_ticks"]))]
    if shuffle_window > 0:
        perm = bounded_shuffle(ev["channel"], shuffle_window, rng)
        ev = ev[perm]
        ev["fault"][perm != np.arange(len(ev))] |= F_REORDERED
    width = ev["fall_ticks"] - ev["rise_ticks"]
    sat = width > board.width_max
    ev["fault"][sat] |= F_SATURATED
    rec = np.zeros(len(ev), PULSE_DTYPE)
    rec["rise"] = (ev["rise_ticks"] % board.counter_mod).astype(np.uint32)
    rec["width"] = np.minimum(width, board.width_max).astype(np.uint16)
    rec["channel"] = ev["channel"]
    rec["flags"] = np.where(sat, board.flag_width_saturated, 0).astype(np.uint8)
    return rec, ev

"""Fault injection for the decoder's fault tests: every knob off by default.

Each injected fault is logged in the pulse truth (kind reflection/noise/ambient, or a bit of
the `fault` column) and counted in SimResult.fault_log.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# bits of pulse_truth["fault"]
F_REFLECTION = 0x01   # a reflection (also kind == reflection)
F_INJECTED = 0x02     # a noise or ambient pulse (also its kind)
F_PARTIAL_SYNC = 0x04  # a sync copy of a flash whose copies on other photodiodes were dropped
F_REORDERED = 0x08    # this record left its falling-edge place (out-of-order fault)
F_MERGED = 0x10       # overlapping pulses on one channel became this one record
F_SATURATED = 0x20    # width saturated at the board's maximum


@dataclass
class Faults:
    counter_start: int = 0   # capture counter value at t = 0 s (test wrap-around near 2**32)
    blocked: list[tuple[int, float, float]] = field(default_factory=list)
    """(station index, t0, t1): no flashes or sweeps from that station during [t0, t1]."""
    stations_present: list[int] | None = None   # indices of stations switched on (None: all)
    reflection_p: float = 0.0                   # probability a sweep pulse gets a reflection
    reflection_delay_s: tuple[float, float] = (20e-6, 150e-6)  # after the direct pulse
    reflection_width_factor: float = 0.6
    noise_rate_hz: float = 0.0                  # short noise pulses, per channel
    noise_width_s: tuple[float, float] = (0.02e-6, 2e-6)
    ambient_rate_hz: float = 0.0                # long ambient pulses, per channel
    ambient_width_s: tuple[float, float] = (200e-6, 2e-3)
    sync_drop_p: float = 0.0                    # probability each sync copy is lost
    shuffle_window: int = 0                     # records move up to this many places

    def present(self, index: int) -> bool:
        return self.stations_present is None or index in self.stations_present

    def active(self, index: int, t: np.ndarray) -> np.ndarray:
        """Station `index` emits at times t (not blocked)."""
        ok = np.full(np.shape(t), self.present(index), bool)
        for s, t0, t1 in self.blocked:
            if s == index:
                ok &= ~((t >= t0) & (t <= t1))
        return ok


def poisson_pulses(rate_hz: float, width_s: tuple[float, float], channels: np.ndarray,
                   t0: float, t1: float, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random pulses on each channel: rise times, widths, channel index into `channels`."""
    if rate_hz <= 0 or t1 <= t0:
        return np.zeros(0), np.zeros(0), np.zeros(0, int)
    counts = rng.poisson(rate_hz * (t1 - t0), len(channels))
    idx = np.repeat(np.arange(len(channels)), counts)
    rise = rng.uniform(t0, t1, len(idx))
    width = rng.uniform(width_s[0], width_s[1], len(idx))
    return rise, width, idx


def bounded_shuffle(channel: np.ndarray, window: int, rng) -> np.ndarray:
    """A permutation of records that moves each one at most `window` places and keeps every
    channel's own records in order (one channel's edges come from one capture unit)."""
    n = len(channel)
    if window <= 0 or n < 2:
        return np.arange(n)
    perm = np.argsort(np.arange(n) + rng.uniform(0, window, n), kind="stable")
    out = np.empty(n, dtype=np.int64)
    new_channel = channel[perm]
    for c in np.unique(channel):
        out[new_channel == c] = np.nonzero(channel == c)[0]
    return out


def lost_bursts(n_records: int, n_bursts: int, lo: int, hi: int, rng) -> np.ndarray:
    """The board's capture ring overflowing: a keep mask over n_records that loses n_bursts
    bursts of lo..hi consecutive records (the ISR drops what does not fit; the board counts
    them in STATUS ring_overflows, the decoder never sees that count)."""
    keep = np.ones(n_records, bool)
    if n_records <= hi:
        return keep
    for start in rng.integers(0, n_records - hi, n_bursts):
        keep[start:start + rng.integers(lo, hi + 1)] = False
    return keep

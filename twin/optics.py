"""Photodiode optics: what a photodiode can see of a station, and how wide its pulses are.

- acceptance cone: the direction to the station within optics.acceptance_half_angle_deg of
  the photodiode's normal (no datasheet cut-off exists, lighthouse-v1.md: a parameter);
- the station's front half-space (x > 0 in its frame): flashes and fans leave the front panel;
- occlusion: the stage's rays (twin/stage.py);
- sweep width = beam width / (omega * distance), clipped to [sweep_width_min_s, max];
- sync copies: every copy of one flash ends at the same time, weaker copies start later
  (real capture: starts differ by up to a few us, ends line up; data/libsurvive-lh1 README).
  The received amplitude a = sqrt(cos incidence) / distance sets the delay relative to the
  flash's strongest copy, which starts on time: delay = sync_delay_max_s *
  clip(log10(a_max / a), 0, 1), i.e. a copy 20 dB weaker than the strongest starts the
  full sync_delay_max_s late.  So the decoder's flash time (earliest rise) stays unbiased.
"""
from __future__ import annotations

import numpy as np

from lighthouse.config import Optics

from .schedule import OMEGA



def station_geometry(pd_world: np.ndarray, pd_normal: np.ndarray, st_pos: np.ndarray,
                     st_rot: np.ndarray):
    """(..., P, 3) photodiodes and (S, 3) / (S, 3, 3) stations (world_from_station) ->
    distance (..., S, P), cos incidence (..., S, P), x in the station frame (..., S, P)."""
    v = st_pos[:, None, :] - pd_world[..., None, :, :]          # (..., S, P, 3) pd -> station
    dist = np.linalg.norm(v, axis=-1)
    cos_inc = np.einsum("...spi,...pi->...sp", v, pd_normal) / dist
    x_st = -np.einsum("...spi,si->...sp", v, st_rot[:, :, 0])   # boresight component
    return dist, cos_inc, x_st


def visible(cos_inc, x_st, occluded, optics: Optics) -> np.ndarray:
    cone = cos_inc >= np.cos(np.radians(optics.acceptance_half_angle_deg))
    return cone & (x_st > 0.0) & ~occluded


def sweep_width_s(dist, optics: Optics) -> np.ndarray:
    return np.clip(optics.beam_width_m / (OMEGA * dist), optics.sweep_width_min_s,
                   optics.sweep_width_max_s)


def amplitude(dist, cos_inc) -> np.ndarray:
    """Relative received amplitude of a flash (cosine response, 1/distance field)."""
    return np.sqrt(np.clip(cos_inc, 0.0, 1.0)) / dist


def sync_delay_s(amp, seen, optics: Optics) -> np.ndarray:
    """amp, seen: (n, P) amplitudes of one station's flash per slot and which photodiodes
    see it -> (n, P) start delay of each copy behind the slot's strongest copy."""
    a_max = np.max(np.where(seen, amp, 0.0), axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.log10(np.where(seen, a_max / np.maximum(amp, 1e-300), 1.0))
    return optics.sync_delay_max_s * np.clip(ratio, 0.0, 1.0)

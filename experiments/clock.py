"""The receiver's crystal against the stations' rotors (docs/experiments.md, "Clock").

The twin gives the board its own clock error (config.Noise.receiver_clock_ppm: its capture
timer runs at (1 + ppm 1e-6) x nominal); every other error source is off, so what the decoded
angles lose against the twin's exact ones is the clock's alone.  An angle is the time from the
sweeping station's flash to the hit, in ticks, times pi / (slot ticks): a fast crystal
stretches it by ppm, up to ppm x pi/2 ~ 1e-4 rad at 50 ppm at the edge of the field.  The
decoder measures the rate from the slot period and corrects its angles by it
(firmware/DECODER.md "Clock rate"; Decoder(rate_correction=...), Decoder.rate_ppm): both
columns are run, and the measured rate is reported beside the configured one.
"""
from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import numpy as np

import twin
from lighthouse import config
from lighthouse import firmware as fw
from lighthouse.formats import write_json
from lighthouse.geometry import ROTOR_PERIOD_S

DEFAULT_PPMS = (0.0, 20.0, 50.0, 100.0)


def correction_available() -> bool:
    return "rate_correction" in inspect.signature(fw.Decoder.__init__).parameters


def angle_errors(res, frames, after_s: float = 0.0) -> np.ndarray:
    """Decoded angles minus the twin's exact ones (rad), every valid angle of the frames from
    after_s on (the decoder's rate estimate settles within its first ~0.3 s)."""
    exp = twin.expected_angles(res.stations_true, res.rig_true, res.node_truth.positions[0],
                               res.node_truth.quats[0])            # (S, P, 2)
    ch = np.concatenate([n.channels for n in res.rig_true.nodes])
    by_ch = np.full((res.rig_true.n_channels,) + exp.shape[:1] + (2,), np.nan)
    by_ch[ch] = exp.transpose(1, 0, 2)
    err = frames.angle - by_ch[None]
    t = (frames.t_ref.astype(np.int64) - int(frames.t_ref[0])) % (1 << res.counter_bits)
    late = (t / res.tick_hz >= after_s)[:, None, None, None]
    return err[frames.valid & np.isfinite(err) & late]


SETTLED_S = 1.0   # figures "settled": frames from 1 s on (DECODER.md: settled by frame 9)


def run_clock(scene_path, *, ppms=DEFAULT_PPMS, seconds: float = 2.0, seed: int = 0,
              jig_pose: str | None = None, out_dir=None, quiet: bool = False) -> dict:
    """Angle error against the receiver's clock error, decoder correction off and on: over
    every frame, and over the frames from SETTLED_S on."""
    scene = config.load_scene(scene_path)
    pose = jig_pose or (next(iter(scene.jig.poses)) if scene.jig else None)
    tick_rad = 2 * np.pi / ROTOR_PERIOD_S / twin.board().tick_hz
    modes = [False, True] if correction_available() else [None]
    rows = []
    for ppm in ppms:
        sc = dataclasses.replace(scene, noise=dataclasses.replace(config.Noise.ideal(),
                                                                  receiver_clock_ppm=float(ppm)))
        res = twin.simulate(sc, seconds, seed=seed, jig_pose=pose)
        for corr in modes:
            kw = {} if corr is None else {"rate_correction": corr}
            dec = fw.Decoder(tick_hz=res.tick_hz, counter_bits=res.counter_bits,
                             n_channels=res.rig_true.n_channels,
                             n_stations=len(res.stations_true), **kw)
            frames = dec.feed(res.pulses) + dec.flush()
            e = np.abs(angle_errors(res, frames))
            es = np.abs(angle_errors(res, frames, SETTLED_S))
            row = {"ppm": float(ppm),
                   "correction": ("as built (the decoder has no clock correction)"
                                  if corr is None else bool(corr)),
                   "angles": int(e.size),
                   "median_abs_error_urad": float(np.median(e) * 1e6) if e.size else None,
                   "max_abs_error_urad": float(e.max() * 1e6) if e.size else None,
                   "max_abs_error_ticks": float(e.max() / tick_rad) if e.size else None,
                   "settled_median_abs_error_urad": float(np.median(es) * 1e6) if es.size else None,
                   "settled_max_abs_error_ticks": float(es.max() / tick_rad) if es.size else None,
                   "measured_ppm": None if np.isnan(dec.rate_ppm) else float(dec.rate_ppm)}
            rows.append(row)
            if not quiet:
                print(f"{ppm:6.1f} ppm, correction {row['correction']}: |angle error| median "
                      f"{row['median_abs_error_urad']:.2f} urad, max {row['max_abs_error_urad']:.2f} "
                      f"urad ({row['max_abs_error_ticks']:.2f} ticks); from {SETTLED_S:g} s: median "
                      f"{row['settled_median_abs_error_urad']:.2f} urad, max "
                      f"{row['settled_max_abs_error_ticks']:.2f} ticks; measured "
                      f"{row['measured_ppm']:+.2f} ppm")
    result = {"scene": str(scene_path), "jig_pose": pose, "seconds": seconds,
              "tick_urad": tick_rad * 1e6, "correction_available": correction_available(),
              "rows": rows}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "clock.json", result)
        if not quiet:
            print(f"written: {out / 'clock.json'}")
    return result

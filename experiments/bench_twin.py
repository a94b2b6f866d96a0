"""`lhtwin bench twin SCENE MOTION`: the twin's speed on a moving scene, and where it goes.

realtime_factor = simulated seconds / wall seconds of one twin.simulate call (everything:
model load, world, schedule, kinematics, rays, sweeps, pulses), the best of `repeats` runs
after a warm-up (the machines are noisy; the median is reported too).  The twin runs on one
core (MuJoCo's ray casts and kinematics are single-threaded, numpy's work here is elementwise).

The per-stage breakdown comes from one more run under cProfile (which slows the Python parts
a little, so the shares are indicative), attributed by function:
- setup: scene model load, true world, OOTX bits, slot schedule (Stage init, _stage_inputs);
- kinematics: the stage's kinematics pass (motion playback, mj_kinematics), node and
  photodiode poses, and the kinematics replayed in the ray pass;
- ray_casts: mj_multiRay (one call per station and sample) and the ray directions;
- optics: acceptance cone, front half-space, amplitudes, sync copy delays;
- sweep_solving: fan-crossing times (twin/sweep.py);
- pulse_building: the rest: events, faults, quantisation, merging, ordering, truth.
"""
from __future__ import annotations

import cProfile
import pstats
import time
from pathlib import Path

import numpy as np

import twin
from lighthouse import config
from twin.motion import load_motion, resolve_motion

SCENES = Path(__file__).resolve().parent.parent / "scenes"
DEFAULT_SCENE = SCENES / "humanoid_2stations.toml"
DEFAULT_MOTION = "gait_in_place"


def _cum(stats: pstats.Stats, file_end: str, name: str) -> float:
    return sum(v[3] for (f, _, n), v in stats.stats.items() if n == name and f.endswith(file_end))


def _builtin_tt(stats: pstats.Stats, name: str) -> float:
    return sum(v[2] for (f, _, n), v in stats.stats.items() if name in n)


def breakdown(stats: pstats.Stats, total: float) -> dict:
    """Seconds per stage of one profiled twin.simulate (see the module docstring)."""
    apply_all = _cum(stats, "stage.py", "apply")        # posers: both passes' kinematics
    ray = _cum(stats, "stage.py", "_ray_pass") - apply_all / 2   # its replayed kinematics
    stage = _cum(stats, "stage.py", "sample")
    out = {
        "setup": (_cum(stats, "simulate.py", "_stage_inputs") + _cum(stats, "stage.py", "__init__")
                  + _cum(stats, "ootx.py", "station_bits") + _cum(stats, "schedule.py",
                                                                   "make_schedule")
                  + _cum(stats, "world.py", "true_stations") + _cum(stats, "world.py",
                                                                    "true_rig")),
        "kinematics": stage - ray,
        "ray_casts": ray,
        "optics": sum(_cum(stats, "optics.py", n) for n in ("station_geometry", "visible",
                                                              "amplitude", "sync_delay_s")),
        "sweep_solving": _cum(stats, "sweep.py", "crossings"),
    }
    out["pulse_building"] = max(total - sum(out.values()), 0.0)
    return out


def bench_twin(scene_path=None, motion_arg=None, seconds: float = 20.0, seed: int = 0,
               repeats: int = 3) -> dict:

    scene = config.load_scene(scene_path or DEFAULT_SCENE)
    motion = load_motion(resolve_motion(motion_arg or DEFAULT_MOTION))
    twin.simulate(scene, 1.0, seed=seed, motion=motion)               # warm-up (imports, caches)
    walls = []
    for _ in range(repeats):
        t = time.perf_counter()
        sim = twin.simulate(scene, seconds, seed=seed, motion=motion)
        walls.append(time.perf_counter() - t)
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    twin.simulate(scene, seconds, seed=seed, motion=motion)
    prof.disable()
    t_prof = time.perf_counter() - t
    stages = breakdown(pstats.Stats(prof), t_prof)
    best = min(walls)
    n_samples = len(sim.node_truth.times)
    return {
        "realtime_factor": seconds / best,
        "realtime_factor_median": seconds / float(np.median(walls)),
        "scene": str(scene.path), "motion": motion.name, "simulated_s": seconds,
        "wall_s": best, "stations": len(sim.stations_true),
        "photodiodes": int(sum(len(n.photodiodes) for n in sim.rig_true.nodes)),
        "samples": n_samples, "pulses": int(len(sim.pulses)),
        "stage_s": {k: round(v, 4) for k, v in stages.items()},
        "stage_share": {k: round(v / t_prof, 3) for k, v in stages.items()},
        "profiled_wall_s": t_prof,
        "us_per_sample": {k: round(v / n_samples * 1e6, 2)
                          for k, v in stages.items() if k in ("kinematics", "ray_casts")},
    }


def format_bench(r: dict) -> str:
    lines = [f"twin: {Path(r['scene']).name} + {r['motion']}, {r['simulated_s']:g} s simulated, "
             f"{r['stations']} stations, {r['photodiodes']} photodiodes: "
             f"{r['realtime_factor']:.0f}x real time (best of runs; median "
             f"{r['realtime_factor_median']:.0f}x)"]
    for k, v in r["stage_s"].items():
        lines.append(f"  {k:<15} {v * 1e3:8.1f} ms  {r['stage_share'][k]:6.1%}")
    return "\n".join(lines)


if __name__ == "__main__":
    import sys
    res = bench_twin(*(sys.argv[1:3]))
    print(format_bench(res))

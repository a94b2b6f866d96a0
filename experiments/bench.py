"""Benchmarks: `lhtwin bench pipeline | solvers | twin SCENE MOTION | estimate` (twin:
bench_twin.py, estimate: bench_estimate.py).

Speed is reported as ratios measured in the same process (the machines are noisy): the
pipeline against real time (simulated seconds per wall second, per stage too), the solvers
against each other on the same measurements.
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path


from lighthouse import config

DEFAULT_SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"


def bench_pipeline(seconds: float = 5.0, scene_path=DEFAULT_SCENE, seed: int = 0) -> dict:
    """Twin -> bytes -> capture file -> C decoder -> estimator, on the jig, timed by stage.

    realtime_factor is the pipeline as lhtwin runs it by default (LM); the paper's
    Nelder-Mead is timed on the same measurements in the same run."""
    import twin
    from lighthouse.capture import make_meta, read_capture, write_capture
    from lighthouse.pipeline import decode_capture, group_measurements
    from estimator.nodes import estimate_nodes

    scene = config.load_scene(scene_path)
    pose = next(iter(scene.jig.poses))
    stages = {}
    t0 = time.perf_counter()
    sim = twin.simulate(scene, seconds, seed=seed, jig_pose=pose)
    stages["twin"] = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bench.lhc"
        t = time.perf_counter()
        meta = make_meta("twin", sim.rig_believed, sim.stations_believed, tick_hz=sim.tick_hz,
                         counter_bits=sim.counter_bits, t0_ticks=sim.t0_ticks)
        write_capture(path, meta, sim.pulses)
        cap = read_capture(path)
        stages["wire"] = time.perf_counter() - t
    t = time.perf_counter()
    dec = decode_capture(cap)
    stages["decode"] = time.perf_counter() - t
    groups = group_measurements(dec.angles, cap.rig, cap.stations)
    t = time.perf_counter()
    poses = estimate_nodes(groups, cap.rig, cap.stations, solver="lm")
    stages["estimate"] = time.perf_counter() - t
    front = stages["twin"] + stages["wire"] + stages["decode"]
    total = front + stages["estimate"]
    # the paper's Nelder-Mead on the same measurements, in the same run
    t = time.perf_counter()
    poses_nm = estimate_nodes(groups, cap.rig, cap.stations, solver="nelder-mead")
    t_nm = time.perf_counter() - t
    return {"realtime_factor": seconds / total,
            "realtime_factor_nelder_mead": seconds / (front + t_nm),
            "nelder_mead_solves_per_s": len(poses_nm) / t_nm,
            "lm_solves_per_s": len(poses) / stages["estimate"],
            "simulated_s": seconds, "wall_s": total, "pulses": int(len(sim.pulses)),
            "solves": len(poses),
            "stage_realtime_factor": {k: seconds / v for k, v in stages.items()},
            "stage_share": {k: v / total for k, v in stages.items()}}


def run(what: str, args) -> dict:
    if what == "pipeline":
        return bench_pipeline(seconds=args.seconds or 5.0)
    if what == "twin":
        from .bench_twin import bench_twin, format_bench
        res = bench_twin(getattr(args, "scene", None), getattr(args, "motion", None),
                         seconds=args.seconds or 20.0)
        print(format_bench(res))
        return res
    if what == "placement":
        from .placement.bench import bench_placement, format_bench
        res = bench_placement(getattr(args, "scene", None), seconds=args.seconds or 10.0,
                              population=getattr(args, "population", None))
        print(format_bench(res))
        return res
    if what == "place-optimisers":
        from .placement.bench import compare_optimisers
        return compare_optimisers(getattr(args, "scene", None))
    if what == "estimate":
        from .bench_estimate import bench_estimate, format_bench as format_estimate
        res = bench_estimate(seconds=args.seconds or 20.0)
        print(format_estimate(res), file=sys.stderr)
        return res
    if what == "solvers":
        from estimator import bench_solvers
        return bench_solvers()
    raise ValueError(what)


if __name__ == "__main__":
    print(bench_pipeline(float(sys.argv[1]) if len(sys.argv) > 1 else 5.0))

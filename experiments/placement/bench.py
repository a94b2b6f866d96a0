"""`lhtwin bench placement [PROBLEM]`: how fast layouts are scored, as ratios in one process.

- the batch objective in this process (layouts per minute, and per layout against the twin's
  own occlusion study of the same motion, experiments.occlusion.occlusion_study, the
  reference it is tested equal to);
- the same generations through a local Dask cluster of 1 and then of 2 workers, back to
  back (the machine is shared: the ratio of the two, measured minutes apart at most, is the
  figure, not the absolute rates).
Default problem: scenes/placement/room_2stations.toml with its motions replaced by `seconds`
of gait_in_place (the target's "5 nodes over 10 s of gait").
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

DEFAULT_PROBLEM = Path(__file__).resolve().parents[2] / "scenes" / "placement" / "room_2stations.toml"


def bench_placement(problem_path=None, seconds: float | None = 10.0, layouts: int = 480,
                    reference_layouts: int = 3, seed: int = 0,
                    population: int | None = None) -> dict:
    """population: layouts per generation (default the problem's): the work each round trip
    to the workers carries."""
    from twin.motion import load_motion, resolve_motion

    from ..fanout import cluster
    from ..occlusion import occlusion_study
    from .layout import encode, guideline
    from .objective import Evaluator
    from .problem import MotionSpec, load_problem
    from .search import _Scorer

    problem = load_problem(problem_path or DEFAULT_PROBLEM)
    if problem_path is None or seconds:
        gait = Path(resolve_motion("gait_in_place")).resolve()
        problem = replace(problem, motions=(MotionSpec(gait, float(seconds or 10.0)),))
    if population:
        problem = replace(problem, search=replace(problem.search, population=int(population)))
    ev = Evaluator(problem)
    pop = problem.search.population
    layouts = max(layouts, 4 * pop)
    gens = max(1, layouts // pop)
    x0 = encode(problem, guideline(problem, ev.templates))
    X = np.clip(x0 + 0.2 * np.random.default_rng(seed).normal(size=(gens * pop, len(x0))), 0, 1)

    t0 = time.perf_counter()
    c0 = time.process_time()
    for g in range(gens):
        ev.evaluate_params(X[g * pop:(g + 1) * pop])
    serial_s = time.perf_counter() - t0
    serial_cpu = time.process_time() - c0

    # the reference: the twin's occlusion study of one layout over the same motion
    scene = ev.scene
    motion = load_motion(problem.motions[0].path)
    t0 = time.perf_counter()
    for _ in range(reference_layouts):
        occlusion_study(scene, motion, problem.motions[0].seconds, seed=seed)
    ref_per_layout = (time.perf_counter() - t0) / reference_layouts

    from ..fanout import on_every_worker
    from .objective import warm

    # 1, 2, 1, 2 workers back to back: each pair's ratio, the machine's load at that moment
    dask, cpu, pairs = {1: [], 2: []}, {1: [], 2: []}, []
    for workers in (1, 2, 1, 2):
        with cluster(workers=workers) as client:
            on_every_worker(client, warm, problem)
            sc = _Scorer(problem, client)
            c0 = sum(client.run(time.process_time).values())
            for g in range(gens):
                sc(X[g * pop:(g + 1) * pop])
            cpu[workers].append(1e3 * (sum(client.run(time.process_time).values()) - c0)
                                / sc.h.evaluated)
            dask[workers].append(60.0 * sc.h.evaluated / sc.h.seconds)
        if workers == 2:
            pairs.append(dask[2][-1] / dask[1][-1])
    import os
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    per_layout = serial_s / (gens * pop)
    return {"problem": str(problem.path), "motion_s": problem.motions[0].seconds,
            "sample_hz": problem.sample_hz, "nodes": len(ev.rig.nodes),
            "stations": problem.n_stations, "layouts": gens * pop,
            "serial_layouts_per_minute": 60.0 / per_layout,
            "serial_cpu_ms_per_layout": 1e3 * serial_cpu / (gens * pop),
            "occlusion_study_s_per_layout": ref_per_layout,
            "speedup_vs_occlusion_study": ref_per_layout / per_layout,
            "dask_layouts_per_minute": {str(k): v for k, v in dask.items()},
            "dask_worker_cpu_ms_per_layout": {str(k): v for k, v in cpu.items()},
            "dask_speedup_2_vs_1": pairs, "population": pop,
            "load_average_1min": load, "cores": os.cpu_count()}


def format_bench(r: dict) -> str:
    d, c = r["dask_layouts_per_minute"], r["dask_worker_cpu_ms_per_layout"]
    runs = lambda v: ", ".join(f"{x:.0f}" for x in v)                     # noqa: E731
    return "\n".join([
        f"placement objective: {r['nodes']} nodes, {r['stations']} stations, "
        f"{r['motion_s']:g} s of motion at {r['sample_hz']:g} Hz, {r['layouts']} layouts, "
        f"generations of {r['population']}",
        f"  in process     {r['serial_layouts_per_minute']:8.0f} layouts/min "
        f"({r['serial_cpu_ms_per_layout']:.1f} ms CPU per layout)",
        f"  occlusion study of one layout: {r['occlusion_study_s_per_layout']:.2f} s "
        f"(the objective is {r['speedup_vs_occlusion_study']:.0f}x faster)",
        f"  Dask 1 worker  {runs(d['1'])} layouts/min (worker CPU {runs(c['1'])} ms/layout)",
        f"  Dask 2 workers {runs(d['2'])} layouts/min (worker CPU {runs(c['2'])} ms/layout)",
        "  speed-up 2 vs 1 workers, back to back: "
        + ", ".join(f"{x:.2f}" for x in r["dask_speedup_2_vs_1"])
        + f"  (load average {r['load_average_1min']:.1f} on {r['cores']} cores)"])


def compare_optimisers(problem_path=None, budget: int = 800, seeds=(0, 1, 2),
                       workers: int | None = None) -> dict:
    """CMA-ES against differential evolution at the same budget, per seed: the best score
    and its coverage, and the layouts each needed to reach 99 % of the better final score."""
    from ..fanout import cluster
    from .problem import load_problem
    from .search import run_search

    problem = load_problem(problem_path or DEFAULT_PROBLEM)
    runs = {"cmaes": [], "de": []}
    with cluster(workers) as client:
        for seed in seeds:
            for opt in runs:
                h = run_search(problem, client=client, seed=seed, budget=budget, optimiser=opt)
                runs[opt].append(h)
    out = {"problem": str(problem.path), "budget": budget, "seeds": list(seeds)}
    for opt, hs in runs.items():
        out[opt] = {"best_score": [h.best["score"] for h in hs],
                    "coverage": [h.best["coverage"] for h in hs],
                    "layouts": [h.evaluated for h in hs]}
    for i in range(len(seeds)):
        target = max(runs["cmaes"][i].best["score"], runs["de"][i].best["score"])
        for opt in runs:
            best = np.maximum.accumulate(runs[opt][i].scores)
            hit = np.flatnonzero(best >= target - 0.01 * abs(target))
            out[opt].setdefault("layouts_to_99pct", []).append(int(hit[0]) + 1 if len(hit)
                                                                else None)
    out["mean_best_score"] = {opt: float(np.mean(out[opt]["best_score"])) for opt in runs}
    return out

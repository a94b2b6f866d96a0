"""The seed paper's single-node experiment (section V.A, Tables I and II) on the twin.

For each jig pose: the twin simulates the hardware stack on the jig, its pulses are framed
into board bytes and written as a capture, the capture is read back and decoded by the C
decoder, and every measurement (one 4-slot cycle) is estimated; the estimates are scored
against the twin's truth.  Nothing is short-cut: the files in --out are the ones the
lhtwin simulate / decode / estimate / score commands would write.
"""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from lhtwin import config
from lhtwin.capture import make_meta, read_capture, write_capture
from lhtwin.formats import read_truth, write_angles, write_json, write_poses, write_truth
from lhtwin.pipeline import decode_capture, group_measurements
from lhtwin.score import dof_stats, pose_errors

from .common import estimate_nodes
from .report import paper_tables

CYCLE_HZ = 30.0          # one measurement per 4-slot cycle
WARMUP_CYCLES = 2        # the decoder's lock, and a first cycle that may start mid-way


def scene_noise(scene: config.Scene, ideal: bool, noise_only: bool) -> config.Scene:
    if ideal:
        return replace(scene, noise=config.Noise.ideal())
    if noise_only:
        return replace(scene, noise=replace(config.Noise.ideal(),
                                            sweep_angle_sigma_rad=scene.noise.sweep_angle_sigma_rad,
                                            sync_jitter_s=scene.noise.sync_jitter_s))
    return scene


def run_pose(scene: config.Scene, pose: str, measurements: int, seed: int, out: Path, *,
             solver: str, ideal: bool, sigma_deg: float = 2.5, calibrated: bool = True,
             progress=None) -> dict:
    import twin

    seconds = (measurements + WARMUP_CYCLES + 2) / CYCLE_HZ
    sim = twin.simulate(scene, seconds, seed=seed, ideal=ideal, jig_pose=pose)
    cap_path = out / f"pose_{pose}.lhc"
    meta = make_meta("twin", sim.rig_believed, sim.stations_believed, tick_hz=sim.tick_hz,
                     counter_bits=sim.counter_bits, t0_ticks=sim.t0_ticks,
                     extra={"scene": str(scene.path), "seed": seed, "jig_pose": pose})
    write_capture(cap_path, meta, sim.pulses)
    t = sim.node_truth
    write_truth(out / f"pose_{pose}.truth.csv", t.times, t.names, t.positions, t.quats)

    cap = read_capture(cap_path)
    dec = decode_capture(cap)
    write_angles(out / f"pose_{pose}.angles.csv", dec.angles)
    rig, stations = cap.rig, cap.stations
    groups = group_measurements(dec.angles, rig, stations, source=str(cap_path))
    node = scene.jig.node
    g = groups[node]
    take = slice(WARMUP_CYCLES, WARMUP_CYCLES + measurements)
    g = type(g)(g.node, g.cycle[take], g.t_s[take], g.angles[take])
    if len(g.cycle) < measurements:
        print(f"warning: pose {pose}: only {len(g.cycle)} of {measurements} measurements decoded",
              file=sys.stderr)
    poses = estimate_nodes({node: g}, rig, stations, solver=solver, sigma_deg=sigma_deg,
                           calibrated=calibrated, progress=progress)
    write_poses(out / f"pose_{pose}.poses.csv", poses)
    err, sel = pose_errors(poses, read_truth(out / f"pose_{pose}.truth.csv"), node)
    return {"stats": dof_stats(err), "ok": int(sel.sum()), "estimates": len(poses),
            "decoder": dec.stats, "errors": err, "poses": poses}


def run_paper(scene_path, *, measurements: int = 200, ideal: bool = False, seed: int = 0,
              out_dir, solver: str = "nelder-mead", noise_only: bool = False,
              calibrated: bool = True, quiet: bool = False) -> dict:
    from tqdm import tqdm

    scene = scene_noise(config.load_scene(scene_path), ideal, noise_only)
    if scene.jig is None:
        raise config.InputError(scene_path, "jig", "the paper experiment needs a scene with a jig")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table, details = {}, {}
    poses = list(scene.jig.poses)
    with tqdm(total=measurements * len(poses), desc=f"paper ({solver})", unit="pose",
              disable=None, leave=False, file=sys.stderr) as bar:
        for i, pose in enumerate(poses):
            r = run_pose(scene, pose, measurements, seed + 1000 * i, out, solver=solver,
                         ideal=ideal, calibrated=calibrated, progress=bar.update)
            table[pose] = {dof: {k: v for k, v in s.items() if k.startswith(("mae", "std"))}
                           for dof, s in r["stats"].items()}
            details[pose] = {"ok": r["ok"], "estimates": r["estimates"], "stats": r["stats"],
                             "decoder": r["decoder"]}
    write_json(out / "paper_table.json", table)
    write_json(out / "paper_details.json", {
        "scene": str(scene.path), "measurements": measurements, "seed": seed, "ideal": ideal,
        "noise_only": noise_only, "solver": solver, "likelihood_sigma_deg": 2.5,
        "angle_noise_sigma_rad": scene.noise.sweep_angle_sigma_rad, "poses": details})
    if not quiet:
        print(paper_tables(table))
        mode = "ideal" if ideal else ("angle noise only" if noise_only else
                                      "default error sources")
        print(f"{mode}; angle noise {scene.noise.sweep_angle_sigma_rad:g} rad (1 sigma); "
              f"likelihood sigma 2.5 deg; solver {solver}; "
              + ", ".join(f"{p}: {d['ok']}/{d['estimates']} ok" for p, d in details.items()))
        print(f"written: {out / 'paper_table.json'}")
    return table

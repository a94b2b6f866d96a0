"""Station self-calibration end to end (docs/station-calibration.md): a calibration capture
-> estimator.stations.calibrate_stations -> the station file and the report, scored against
the twin's truth where the capture came from the twin; and the simulated procedure the
experiments run before they measure (`lhtwin paper --calibrate-stations`).
"""
from __future__ import annotations

import dataclasses
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator.api import estimate_batch
from estimator.model import MeasurementModel
from estimator.nodes import stations_with_ootx
from estimator.prior import Prior
from estimator.stations import (
    BundleModel, _rig_poses, calibrate_stations, keep_samples, observations, rigid_body,
    solve_bundle
)
from evaluation.stations import station_errors
from lighthouse import config
from lighthouse.formats import read_angles, read_truth, sidecar, write_json
from lighthouse.libsurvive import import_recording

from .common import capture_and_decode

SCENES = Path(__file__).resolve().parent.parent / "scenes"
CALIBRATION_SECONDS = 60.0


def station_extras(cal) -> dict:
    """The keys a calibrated station carries in its file: its 1-sigma per axis (the worst
    axis; lighthouse.config.Station's position_sigma_m, orientation_sigma_deg) and its
    covariance."""
    out = {}
    for s in cal.stations:
        ps, os_ = cal.axis_sigmas(s.name)
        out[s.name] = {"position_sigma_m": ps, "orientation_sigma_deg": os_,
                       "covariance": [[float(v) for v in row] for row in cal.covariance[s.name]]}
    return out


def twin_truth(capture_path):
    """(true stations, truth track) from a twin capture's sidecars, or None."""
    if capture_path is None:
        return None
    st_path = sidecar(Path(capture_path), ".stations_true.json")
    tr_path = sidecar(Path(capture_path), ".truth.csv")
    if not (st_path.is_file() and tr_path.is_file()):
        return None
    doc = config.read_document(st_path)
    return config.parse_stations({"stations": doc["stations"]}, st_path), read_truth(tr_path)


def calibrate_and_report(table, rig, stations, out, *, initial=None, report_path=None,
                         capture_path=None, source="angles", quiet=False) -> dict:
    """Calibrate, write the station file `out` (with each station's sigmas) and the report.

    The report (report_path, else <out stem>.calibration.json beside out when the capture
    came from the twin) holds the calibration (estimator.stations.StationCalibration.report)
    and, with the twin's truth, each station's errors in the same gauge
    (evaluation.stations.station_errors).  Returns (calibration, report)."""
    from tqdm import tqdm

    with tqdm(total=4, desc="calibrate-stations", disable=None, leave=False,
              file=sys.stderr) as bar:
        cal = calibrate_stations(table, rig, stations, initial=initial, source=source,
                                 progress=bar.update)
    config.write_stations(out, cal.stations, station_extras(cal))
    report = cal.report()
    truth = twin_truth(capture_path)
    if truth is not None:
        errs = station_errors(cal, truth[0], truth[1], rig.nodes[0].name)
        for name, e in errs["stations"].items():
            report["stations"][name].update(e)
        report["truth_alignment"] = errs["alignment"]
        report["truth"] = str(sidecar(Path(capture_path), ".stations_true.json"))
        if report_path is None:
            report_path = sidecar(Path(out), ".calibration.json")
    if report_path is not None:
        write_json(report_path, report)
    if not quiet:
        print(summary(report))
        print(f"written: {out}" + (f", {report_path}" if report_path else ""))
    return cal, report


def summary(report: dict) -> str:
    lines = [f"station calibration: {report['status']}; residual rms "
             f"{report['residual_rms_rad'] * 1e6:.1f} urad over {report['angles_used']} angles, "
             f"{report['samples']} samples; {report['gauge']['description']}"]
    for name, s in report["stations"].items():
        line = (f"  {name}: position {np.round(s['position_m'], 4).tolist()} m "
                f"+- {s['position_sigma_m'] * 1e3:.2f} mm, orientation +- "
                f"{s['orientation_sigma_deg']:.3f} deg")
        if "position_error_m" in s:
            line += (f"; vs truth {s['position_error_m'] * 1e3:.2f} mm, "
                     f"{s['orientation_error_deg']:.3f} deg")
        lines.append(line)
    for m in report.get("rig_measurements", []):
        if m["distance_m"] is None:
            lines.append(f"  rig as built: {m['between'][0]}-{m['between'][1]} not measured "
                         "(no distance_m in the rig file): the scale of every station rests on "
                         "the construction tolerance; measure it and enter the reading")
            continue
        lines.append(f"  rig as built: {m['between'][0]}-{m['between'][1]} read "
                     f"{m['distance_m']:.5f} m (+- {m['sigma_m'] * 1e3:.2f} mm; design "
                     f"{m['nominal_m']:.5f} m): +- {m['prior_sigma_m'] * 1e3:.2f} -> "
                     f"{m['posterior_sigma_m'] * 1e3:.2f} mm")
    if report["dropped"]:
        lines.append(f"  dropped: {report['dropped']}")
    for u in report["unobserved"]:
        sig = f" (sigma {u['sigma']:.3g} {u['unit']})" if u["sigma"] is not None else ""
        lines.append(f"  not observed: {u['station']}: {u['what']}{sig}")
    return "\n".join(lines)


def calibration_scene(scene: config.Scene, calibration_scene_path) -> config.Scene:
    """The calibration procedure (a scene file: the bar, its motion and its construction
    errors) in the experiment's room: the experiment scene's stations and station errors."""
    cal = config.load_scene(calibration_scene_path)
    n = scene.noise
    noise = replace(cal.noise, station_position_sigma_m=n.station_position_sigma_m,
                    station_orientation_sigma_deg=n.station_orientation_sigma_deg,
                    sweep_angle_sigma_rad=n.sweep_angle_sigma_rad,
                    sync_jitter_s=n.sync_jitter_s, calibration=n.calibration)
    return replace(cal, stations=scene.stations, noise=noise)


def calibrate_room(scene: config.Scene, calibration_scene_path, out, *, seed: int,
                   station_seed: int, seconds: float = CALIBRATION_SECONDS,
                   ideal: bool = False, quiet: bool = True):
    """Simulate the calibration capture in the scene's room (the room's stations drawn from
    station_seed), decode it, calibrate: writes calibration.lhc (+ sidecars),
    calibrated_stations.json and calibration.json in out.  Returns (calibrated stations with
    the decoded OOTX calibration, report)."""

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sc = calibration_scene(scene, calibration_scene_path)
    cap, dec, _, _, _ = capture_and_decode(sc, seconds, seed, out, "calibration", ideal=ideal,
                                           station_seed=station_seed)
    stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    cal, report = calibrate_and_report(dec.angles, cap.rig, stations,
                                       out / "calibrated_stations.json",
                                       report_path=out / "calibration.json",
                                       capture_path=cap.path, source=str(cap.path), quiet=quiet)
    used = with_stations(stations, cal.stations)
    report["calibration_scene"] = str(calibration_scene_path)
    write_json(out / "calibration.json", report)
    return used, report


def stations_used(report: dict | None, path: str) -> dict:
    """What an experiment's JSON says about its stations."""
    if report is None:
        return {"source": "survey (the scene's station file, as the capture's META carries it)"}
    return {"source": "calibrated (lhtwin calibrate-stations on a simulated calibration capture)",
            "file": path, "status": report["status"],
            "stations": {n: {k: s[k] for k in ("position_m", "quat_wxyz", "position_sigma_m",
                                               "orientation_sigma_deg", "position_error_m",
                                               "orientation_error_deg") if k in s}
                         for n, s in report["stations"].items()}}


def with_stations(stations, calibrated) -> list:
    """The capture's stations with the calibrated poses put in, by name."""
    if calibrated is None:
        return stations
    by_name = {s.name: s for s in calibrated}
    return [_calibrated(s, by_name[s.name]) if s.name in by_name else s for s in stations]


def _calibrated(s, cal):
    """s with cal's pose and, where config.Station has them, its sigmas."""
    have = {f.name for f in dataclasses.fields(s)}
    sig = {k: getattr(cal, k) for k in ("position_sigma_m", "orientation_sigma_deg") if k in have}
    return replace(s, pose=cal.pose, **sig)


def bench_calibrate_stations(seconds: float = 60.0, seed: int = 0, out=None) -> dict:
    """CPU seconds of calibrate_stations on a simulated capture of `seconds` in the jig's
    room, against the CPU seconds of one batched MAP estimate of the same samples' rig poses
    with the true stations (the baseline, measured in the same process)."""
    import tempfile
    import time

    scene = config.load_scene(SCENES / "calibration_jig.toml")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out or tmp)
        cap, dec, _, sim, _ = capture_and_decode(scene, seconds, seed, folder, "bench_calibration")
        stations, _ = stations_with_ootx(cap.stations, dec.ootx)
        t0 = time.process_time()
        cal = calibrate_stations(dec.angles, cap.rig, stations)
        t_cal = time.process_time() - t0
        obs = observations(dec.angles, cap.rig, stations)
        model = MeasurementModel(rigid_body(cap.rig), stations)
        t0 = time.process_time()
        estimate_batch(obs.dense(), model, sigma=1e-3, prior=Prior.none(), covariance=False)
        t_base = time.process_time() - t0
    return {"capture_s": seconds, "samples": int(len(cal.rig_times)), "angles": cal.n_angles,
            "calibrate_cpu_s": t_cal, "baseline_map_batch_cpu_s": t_base,
            "ratio_to_baseline": t_cal / t_base if t_base > 0 else None,
            "target_cpu_s": 10.0, "status": cal.status}


# ---------------------------------------------------------------- the real capture
REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "libsurvive-lh1"


def libsurvive_inputs(data_dir, out, device: str = "HMD"):
    """(angles, rig, stations, libsurvive's stations) of a libsurvive recording, through
    `lhtwin import-libsurvive` (lighthouse.libsurvive.import_recording into out: the
    decoder's angles, the device's CONFIG photodiodes as the rig, the decoded OOTX) with the
    station poses libsurvive solved (lighthouses.json beside the recording)."""

    data_dir = Path(data_dir)
    lh = data_dir / "lighthouses.json"
    res = import_recording(data_dir / "hmd.rec.gz", out, devices=[device],
                           stations_json=lh if lh.is_file() else None)[device]
    meta = config.read_document(sidecar(res["angles"], ".meta.json"))
    rig = config.parse_rig(meta["rig"], res["angles"])
    theirs = config.parse_stations({"stations": meta["stations"]}, res["angles"])
    stations, _ = stations_with_ootx(theirs, {int(k): v for k, v in
                                              (meta.get("ootx") or {}).items()})
    return read_angles(res["angles"]), rig, stations, theirs


def fixed_station_residual(table, rig, stations) -> float:
    """The residual rms of the same capture with the stations held at the given poses and
    only the rig's poses fitted (the same model and solver): how well those stations explain
    the angles."""

    obs = observations(table, rig, stations)
    node = rigid_body(rig)
    rp, rr, ok = _rig_poses(node, obs.stations, obs.dense())
    obs = keep_samples(obs, ok, "no start")
    model = BundleModel(obs)
    st_pos = np.array([s.pose.position for s in obs.stations])
    st_rot = np.array([s.pose.rotation.as_matrix() for s in obs.stations])
    sol = solve_bundle(model, st_pos, st_rot, rp[ok], rr[ok], None,
                       fixed_stations=tuple(range(len(stations))))
    r = model.predict(sol.st_pos, sol.st_rot, sol.rig_pos, sol.rig_rot, jacobian=False)
    return float(np.sqrt(np.mean(r * r)))


def relative_pose(a, b):
    """b's pose in a's frame: (position (3,), Rotation)."""
    ra = a.pose.rotation
    return ra.inv().apply(b.pose.position - a.pose.position), ra.inv() * b.pose.rotation


def real_capture(out, data_dir=REAL_DIR, quiet: bool = False) -> dict:
    """Calibrate the two stations of the real capture from no survey, the headset as the
    known rig, and compare their relative pose with libsurvive's solve (lighthouses.json).
    Writes the import (out/import), real_stations.json and real_calibration.json in out."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table, rig, stations, theirs = libsurvive_inputs(data_dir, out / "import")
    cal, report = calibrate_and_report(table, rig, stations, out / "real_stations.json",
                                       report_path=out / "real_calibration.json",
                                       source=str(data_dir), quiet=quiet)
    ours = {s.name: s for s in cal.stations}
    first, second = theirs[0], theirs[1]
    p_ours, r_ours = relative_pose(ours[first.name], ours[second.name])
    p_theirs, r_theirs = relative_pose(first, second)
    cmp = {"baseline_m": {"ours": float(np.linalg.norm(p_ours)),
                          "libsurvive": float(np.linalg.norm(p_theirs))},
           "relative_position_difference_m": float(np.linalg.norm(p_ours - p_theirs)),
           "relative_position_ours_m": p_ours.tolist(),
           "relative_position_libsurvive_m": p_theirs.tolist(),
           "relative_rotation_difference_deg": float(np.degrees(
               (r_theirs.inv() * r_ours).magnitude())),
           "our_sigmas": {n: cal.sigmas(n) for n in ours},
           "note": f"the pose of {second.name} in {first.name}'s station frame: free of either "
                   "solve's gauge; libsurvive's: lighthouses.json"}
    cmp["residual_rms_rad"] = {"ours": cal.residual_rms_rad,
                               "libsurvive_stations": fixed_station_residual(table, rig, theirs)}
    report["libsurvive_comparison"] = cmp
    write_json(out / "real_calibration.json", report)
    if not quiet:
        print(f"relative pose of {second.name} in {first.name}'s frame vs libsurvive: baseline "
              f"{cmp['baseline_m']['ours']:.4f} m (libsurvive {cmp['baseline_m']['libsurvive']:.4f}"
              f" m), position differs by {cmp['relative_position_difference_m'] * 1e3:.1f} mm, "
              f"rotation by {cmp['relative_rotation_difference_deg']:.3f} deg; residual rms "
              f"{cmp['residual_rms_rad']['ours'] * 1e6:.1f} urad (libsurvive's stations: "
              f"{cmp['residual_rms_rad']['libsurvive_stations'] * 1e6:.1f} urad)")
    return report


def main(argv=None) -> int:
    """python3 -m experiments.station_calibration real OUT: the real capture's calibration."""
    import argparse

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("what", choices=["real"])
    ap.add_argument("out")
    ap.add_argument("--data", default=str(REAL_DIR))
    a = ap.parse_args(argv)
    real_capture(a.out, a.data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

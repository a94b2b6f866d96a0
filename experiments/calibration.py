"""The error the stations' calibration correction removes (docs/experiments.md).

The paper experiment (experiments/paper.py) with the twin applying every station's
calibration errors (phase, tilt, curve, gibphase, gibmag per rotor; lighthouse.geometry.
measured_angles), estimated twice on the same captures' seeds: once with the ideal atan2
model (correction off) and once with the model corrected by the calibration decoded from the
stations' OOTX (the station file's where no OOTX frame was decoded; the run says which).
Default: angle noise + calibration errors only, so that the difference is the calibration's
alone; all_errors=True keeps every error source of the scene on.
"""
from __future__ import annotations

from pathlib import Path

import lighthouse.geometry as geometry
from estimator import MeasurementModel, Prior
from estimator.api import estimate_batch
from estimator.nodes import DEFAULT_SOLVER, estimate_nodes, stations_with_ootx
from evaluation.report import LABELS, UNITS
from evaluation.score import DOFS
from lighthouse import libsurvive as ls
from lighthouse.config import Node, Photodiode, Station
from lighthouse.formats import write_json
from lighthouse.geometry import Calibration, StationPose
from lighthouse.libsurvive import lh_to_station, station_rotation_from_libsurvive
from lighthouse.pipeline import group_measurements

from .paper import run_paper


def run_calibration(scene_path, *, measurements: int = 200, seed: int = 0, out_dir,
                    solver: str = DEFAULT_SOLVER, all_errors: bool = False,
                    quiet: bool = False, real_capture: bool = False) -> dict:
    out = Path(out_dir)
    tables = {}
    for key, corrected in (("correction_off", False), ("correction_on", True)):
        if not quiet:
            print(f"== calibration errors on, estimator {'with' if corrected else 'without'} "
                  "the calibration correction ==")
        tables[key] = run_paper(scene_path, measurements=measurements, seed=seed,
                                out_dir=out / key, solver=solver, noise_only=not all_errors,
                                calibration_errors=True, calibrated=corrected, quiet=quiet,
                                label=("every error source" if all_errors else
                                       "angle noise + calibration errors")
                                + (", correction on" if corrected else ", correction off"))
        if not quiet:
            print()
    summary = {}
    for pose in tables["correction_on"]:
        summary[pose] = {}
        for k, dof in enumerate(DOFS):
            u = UNITS[k]
            off = tables["correction_off"][pose][dof][f"mae_{u}"]
            on = tables["correction_on"][pose][dof][f"mae_{u}"]
            summary[pose][dof] = {f"mae_off_{u}": off, f"mae_on_{u}": on,
                                  f"removed_{u}": None if off is None or on is None else off - on}
    result = {"mode": "every error source" if all_errors else "angle noise + calibration errors",
              "measurements": measurements, "seed": seed, "solver": solver,
              "tables": tables, "mae_summary": summary}
    if real_capture:
        if not quiet:
            print("== the calibration model's signs on the real capture (libsurvive HMD) ==")
        result["real_capture_sign_check"] = real_capture_sign_check(quiet=quiet)
        result["curve_sign_with_a_free_station"] = curve_sign_with_a_free_station(quiet=quiet)
    write_json(out / "calibration.json", result)
    if not quiet:
        print(format_summary(summary))
        print(f"written: {out / 'calibration.json'}")
    return result


def format_summary(summary: dict) -> str:
    poses = list(summary)
    lines = ["MAE without -> with the calibration correction",
             f"{'':8}" + "".join(f"{'pose ' + p:>26}" for p in poses)]
    for k, dof in enumerate(DOFS):
        u = UNITS[k]
        cells = [f"{summary[p][dof][f'mae_off_{u}']:9.3f} -> {summary[p][dof][f'mae_on_{u}']:7.3f} {u:>3}"
                 for p in poses]
        lines.append(f"{LABELS[k]:8}" + "".join(f"{c:>26}" for c in cells))
    return "\n".join(lines)


# ---------------------------------------------------------------- the real capture
REAL_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "libsurvive-lh1"


def real_capture_sign_check(data_dir=REAL_DIR, cycles: int = 120, quiet: bool = False) -> dict:
    """Check the calibration model's signs on the real capture (a Vive HMD, two V1 stations):
    the HMD pose is fitted per 4-sweep cycle to libsurvive's A angles with our estimator, the
    stations at libsurvive's solved poses with their OOTX calibration (lighthouses.json),
    under each variant of the model (a field's sign flipped, ...).  The variant the hardware
    follows leaves the smallest residuals; a wrong sign of a term the size of the phase
    (~0.05 rad) leaves tens of mrad."""
    import gzip
    import json

    import numpy as np

    data_dir = Path(data_dir)
    cfg, rows = None, []
    with gzip.open(data_dir / "hmd.rec.gz", "rt") as f:
        for line in f:
            parts = line.split()
            if len(parts) > 2 and parts[2] == "CONFIG":
                cfg = json.loads(line.split(None, 3)[3])
            elif len(parts) > 8 and parts[2] == "A":
                rows.append((float(parts[0]), int(parts[3]), int(parts[4]) & 1, float(parts[7]),
                             int(parts[8])))
    a = np.array(rows)
    lc = cfg["lighthouse_config"]
    pts, nrm = np.array(lc["modelPoints"], float), np.array(lc["modelNormals"], float)
    node = Node("hmd", [Photodiode(f"p{i}", i, pts[i], nrm[i] / np.linalg.norm(nrm[i]))
                        for i in range(len(pts))])
    lh = json.loads((data_dir / "lighthouses.json").read_text())

    def stations(variant):
        out = []
        for k in (0, 1):
            d = lh[f"lighthouse{k}"]
            pose = np.array(d["pose"], float)
            # the station frame conversion and the index rule: lighthouse/libsurvive.py;
            # the model's columns are this list's order, i.e. libsurvive's lh
            r = station_rotation_from_libsurvive(pose[3:7])
            cal = Calibration(*(np.array(d[n], float) for n in
                                ("fcalphase", "fcaltilt", "fcalcurve", "fcalgibpha", "fcalgibmag")))
            out.append(Station(f"L{k}", lh_to_station(k), StationPose(pose[:3], r),
                               variant(cal)))
        return out

    cyc = np.floor((a[:, 0] - a[0, 0]) * 30.0).astype(int)
    ucyc, ci = np.unique(cyc, return_inverse=True)
    ang = np.full((len(ucyc), len(pts), 2, 2), np.nan)
    ang[ci, a[:, 1].astype(int), a[:, 4].astype(int), a[:, 2].astype(int)] = a[:, 3]
    present = ~np.isnan(ang)
    keep = (present.reshape(len(ang), -1).sum(axis=1) >= 20) & present.any(axis=(1, 3)).all(axis=1)
    ang = ang[keep][:cycles]

    def flip(fields):
        return lambda c: Calibration(**{f: (-1.0 if f in fields else 1.0) * np.asarray(getattr(c, f))
                                        for f in Calibration.FIELDS})
    variants = {"no calibration": lambda c: Calibration(), "as modelled": lambda c: c}
    for f in Calibration.FIELDS:
        variants[f"{f} sign flipped"] = flip({f})
    variants["curve zero"] = lambda c: Calibration(c.phase, c.tilt, np.zeros(2), c.gibphase,
                                                   c.gibmag)
    variants["rotor sets swapped"] = lambda c: Calibration(
        **{f: np.asarray(getattr(c, f))[::-1] for f in Calibration.FIELDS})
    result = {"cycles": int(len(ang)), "variants": {}}
    for name, variant in variants.items():
        model = MeasurementModel(node, stations(variant))
        ests = estimate_batch(ang, model, sigma=1e-3, prior=Prior.none(), covariance=False)
        rms = np.array([e.rms_residual_rad for e in ests if e.ok])
        result["variants"][name] = {"ok": int(len(rms)), "median_rms_mrad": float(np.median(rms) * 1e3),
                                    "q25_mrad": float(np.percentile(rms, 25) * 1e3),
                                    "q75_mrad": float(np.percentile(rms, 75) * 1e3)}
        if not quiet:
            v = result["variants"][name]
            print(f"{name:22s} {v['ok']:4d}/{len(ests)} fitted; rms residual median "
                  f"{v['median_rms_mrad']:.3f} mrad (quartiles {v['q25_mrad']:.3f}-{v['q75_mrad']:.3f})")
    return result


def curve_sign_with_a_free_station(cycles: int = 40, signs=(1.0, -1.0, 0.0),
                                   quiet: bool = False) -> dict:
    """Does the real capture tell the curve term's sign once the stations' poses are not
    libsurvive's?  libsurvive solved its LH_POSE with its own "+ curve" model, so a check at
    those poses (real_capture_sign_check) favours "+" by construction.  Here the HMD's poses
    over `cycles` cycles and station LH1's pose (LH0 fixed: the gauge) are fitted jointly by
    least squares under each sign (lighthouse.geometry.CURVE_SIGN set for the run); the rms
    residuals say whether the data separate the signs."""
    from dataclasses import replace

    import numpy as np
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix
    from scipy.spatial.transform import Rotation

    rec = ls.read_recording(REAL_DIR / "hmd.rec.gz", "HMD")
    d = ls.decode_device(rec)
    stations, _ = stations_with_ootx(d.stations, {k: v for k, v in d.ootx.items() if v})
    g = group_measurements(d.angles, d.rig, stations)["HMD"]
    sel = np.linspace(30, len(g.cycle) - 1, cycles).astype(int)
    g = replace(g, cycle=g.cycle[sel], t_s=g.t_s[sel], angles=g.angles[sel])
    a = g.angles
    mask = ~np.isnan(a)
    pts = d.rig.nodes[0].positions
    free = 1                                    # LH1's column; LH0 fixed
    n = len(sel)
    rows = np.argwhere(mask)
    sparsity = lil_matrix((len(rows), 6 * n + 6), dtype=int)
    for k, (i, _, s, _) in enumerate(rows):
        sparsity[k, 6 * i:6 * i + 6] = 1
        if s == free:
            sparsity[k, 6 * n:] = 1
    saved = geometry.CURVE_SIGN
    out = {"cycles": int(n), "free_station": stations[free].name, "signs": {}}
    try:
        for sign in signs:
            geometry.CURVE_SIGN = float(sign)
            poses = estimate_nodes({"HMD": g}, d.rig, stations)
            ok = poses.status == "ok"
            first = int(np.argmax(ok))
            x0 = np.concatenate([np.concatenate([poses.position[i if ok[i] else first],
                                                 geometry.quat_wxyz_to_rotation(
                                                     poses.quat_wxyz[i if ok[i] else first]).as_rotvec()])
                                 for i in range(n)]
                                + [stations[free].pose.position,
                                   stations[free].pose.rotation.as_rotvec()])

            def residuals(x):
                pw = Rotation.from_rotvec(x[:6 * n].reshape(n, 6)[:, 3:]).as_matrix() @ pts.T
                pw = pw.transpose(0, 2, 1) + x[:6 * n].reshape(n, 6)[:, None, :3]   # (n, P, 3)
                pred = np.empty(a.shape)
                for s, st in enumerate(stations):
                    c, r = ((x[6 * n:6 * n + 3], Rotation.from_rotvec(x[6 * n + 3:]))
                            if s == free else (st.pose.position, st.pose.rotation))
                    pred[:, :, s, :] = geometry.measured_angles((pw - c) @ r.as_matrix(),
                                                                st.calibration)
                return (pred - np.nan_to_num(a))[mask]
            r0 = residuals(x0)
            sol = least_squares(residuals, x0, jac_sparsity=sparsity, x_scale="jac")
            moved = (np.linalg.norm(sol.x[6 * n:6 * n + 3] - stations[free].pose.position),
                     (Rotation.from_rotvec(sol.x[6 * n + 3:]) * stations[free].pose.rotation.inv())
                     .magnitude())
            out["signs"][f"{sign:+g}"] = {
                "rms_start_mrad": float(np.sqrt(np.mean(r0 ** 2)) * 1e3),
                "rms_station_refitted_mrad": float(np.sqrt(np.mean(sol.fun ** 2)) * 1e3),
                "station_moved_mm": float(moved[0] * 1e3),
                "station_turned_deg": float(np.degrees(moved[1]))}
            if not quiet:
                v = out["signs"][f"{sign:+g}"]
                print(f"curve sign {sign:+g}: rms {v['rms_start_mrad']:.3f} mrad at "
                      f"libsurvive's stations (the per-cycle estimates: the fit's start), "
                      f"{v['rms_station_refitted_mrad']:.3f} mrad with "
                      f"{out['free_station']} refitted (moved {v['station_moved_mm']:.0f} mm, "
                      f"{v['station_turned_deg']:.2f} deg)")
    finally:
        geometry.CURVE_SIGN = saved
    return out

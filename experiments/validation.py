"""Estimator validation for CI: a suite (TOML) of cases, each the whole chain
twin -> capture -> the C decoder -> estimator -> score against truth (or a real recording
through the decoder, against libsurvive), judged by its thresholds and against a stored
baseline.  `lhtwin validate` is the command; docs/validation.md the suite format; the figure
names live in experiments/validation_figures.py.

A case runs in one function of plain inputs (run_case), so the cases fan out over Dask
(experiments/fanout.py) and give the same figures serially and on N workers.
"""
from __future__ import annotations

import dataclasses
import math
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import twin
from estimator.api import DEFAULT_PRIOR
from estimator.nodes import estimate_nodes, masks_of, stations_with_ootx
from estimator.prior import Prior
from estimator.track import track_angles
from evaluation.libsurvive import compare_recording
from evaluation.score import Uncertainty, score, truth_at
from lighthouse import config
from lighthouse.errors import InputError
from lighthouse.firmware import STATS_PARTITION
from lighthouse.geometry import measured_angles, quat_wxyz_to_rotation, wrap_angle
from lighthouse.pipeline import group_measurements
from twin.faults import lost_bursts

from . import validation_figures as reg
from .common import capture_and_decode
from .fanout import fan_out
from .validation_suite import RECORD_FAULTS, Case, Suite, load_suite  # noqa: F401  (tests reach it here)

PRINT_PER_CASE = 12           # failures printed per case (the JSON and JUnit have them all)


# ---------------------------------------------------------------- running one case
def _prior(case: Case):
    if isinstance(case.prior, dict):
        return Prior.upright(cone_deg=case.prior["cone_deg"], width_deg=case.prior["width_deg"])
    if case.prior == "body":
        from .multinode import BODY_PRIOR
        return BODY_PRIOR
    return DEFAULT_PRIOR if case.prior == "default" else None     # rig: estimate_nodes' own


def _scene(case: Case):
    scene = config.load_scene(case.scene)
    noise = config.Noise.ideal() if case.ideal else scene.noise
    scene = dataclasses.replace(scene, noise=config.override(noise, case.noise, case.source,
                                                             f"case {case.name}.noise"))
    if case.motion:
        scene = dataclasses.replace(scene, motion=Path(case.motion))
    if case.stations:
        scene = dataclasses.replace(scene, stations=config.load_stations(case.stations))
    return scene


def _record_edit(case: Case):
    """The record-stream edits of [case.faults] as a SimResult -> SimResult."""
    bursts, bits = case.faults.get("lost_bursts"), case.faults.get("counter_bits")
    if bursts is None and bits is None:
        return None

    def edit(sim):
        pulses, truth = sim.pulses, sim.pulse_truth
        if bursts is not None:
            keep = lost_bursts(len(pulses), *bursts, np.random.default_rng([case.seed, 7]))
            pulses, truth = pulses[keep], truth[keep]
        out = dataclasses.replace(sim, pulses=pulses.copy(), pulse_truth=truth)
        if bits is not None and bits < sim.counter_bits:
            mask = (1 << bits) - 1
            out.pulses["rise"] &= mask
            out = dataclasses.replace(out, counter_bits=bits, counter_start=sim.counter_start & mask)
        return out
    return edit


def angle_errors(angles, truth, sim) -> np.ndarray:
    """Per decoded angle: decoded - true (rad), the true angle from the true stations (with
    their calibration) and the true rig at the node's true pose at the angle's own time."""
    err = np.full(len(angles.angle), np.nan)
    if not len(err):
        return err
    stations = {s.name: s for s in sim.stations_true}
    pd_of = {f"{n.name}/{p.name}": (n.name, p.position) for n in sim.rig_true.nodes
             for p in n.photodiodes}
    node = np.array([pd_of[p][0] for p in angles.photodiode], dtype=object)
    local = np.array([pd_of[p][1] for p in angles.photodiode], float).reshape(-1, 3)
    world = np.zeros_like(local)
    for n in np.unique(node):
        r = node == n
        p, rot = truth_at(truth.nodes[n], angles.t_s[r])
        world[r] = p + rot.apply(local[r])
    for name, st in stations.items():
        r = angles.station == name
        if r.any():
            true = measured_angles(st.pose.to_station(world[r]), st.calibration)
            err[r] = wrap_angle(angles.angle[r] - true[np.arange(r.sum()), angles.rotor[r]])
    return err


def _confident_wrong(poses, truth, node_sel: np.ndarray) -> int:
    """ok poses more than CONFIDENT_WRONG_DEG or CONFIDENT_WRONG_SIGMAS of their own standard
    deviations (any of [p, phi], the covariance's parameterisation) from the truth."""
    n_wrong = 0
    for n in np.unique(poses.node[node_sel]):
        sel = node_sel & (poses.node == n)
        if not sel.any():
            continue
        p_true, r_true = truth_at(truth.nodes[n], poses.t_s[sel])
        r_est = quat_wxyz_to_rotation(poses.quat_wxyz[sel])
        e = np.concatenate([poses.position[sel] - p_true, (r_est * r_true.inv()).as_rotvec()],
                           axis=1)
        wrong = np.degrees(np.linalg.norm(e[:, 3:], axis=1)) > reg.CONFIDENT_WRONG_DEG
        if poses.cov is not None:
            var = np.einsum("nii->ni", poses.cov[sel])
            with np.errstate(invalid="ignore", divide="ignore"):
                z = np.abs(e) / np.sqrt(var)
            wrong |= np.nan_to_num(z, nan=0.0).max(axis=1) > reg.CONFIDENT_WRONG_SIGMAS
        n_wrong += int(wrong.sum())
    return n_wrong


def _flatten(prefix: str, d: dict, out: dict) -> None:
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            _flatten(key, v, out)
        elif v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            out[key] = v


def score_figures(score_json: dict) -> dict:
    """evaluation.score.score()'s per-node numbers as figures NODE.FIGURE (every one that the
    registry names; tests/test_validation.py checks the registry names every leaf)."""
    out = {}
    for node, d in score_json["nodes"].items():
        flat = {}
        _flatten("", d, flat)
        for k, v in flat.items():
            if k in reg.NODE_FIGURES:
                out[f"{node}.{k}"] = v
    return out


def _track_poses(case: Case, cap, dec, rig, stations):
    """The track stage as `lhtwin track` runs it (estimator.track.track_angles: the per-sweep
    filter, one pose row per sweep): the angle noise the capture states (the twin's), or
    estimated from the innovations (tracker = "auto")."""
    sigma = cap.meta.get("angle_noise_sigma_rad") if case.tracker == "stated" else None
    return track_angles(dec.angles, rig, stations, sigma_rad=sigma or None,
                        calibrated=case.calibrated, source=case.name).poses


def _series(poses, truth) -> dict:
    """Per node: times, position and rotation error of the ok poses (for the report)."""
    out = {}
    for n in sorted(set(poses.node)):
        sel = (poses.node == n) & (poses.status == "ok")
        if not sel.any():
            out[n] = {"t": [], "position_mm": [], "rotation_deg": []}
            continue
        p, r = truth_at(truth.nodes[n], poses.t_s[sel])
        ang = np.degrees((quat_wxyz_to_rotation(poses.quat_wxyz[sel]) * r.inv()).magnitude())
        out[n] = {"t": poses.t_s[sel].tolist(),
                  "position_mm": (np.linalg.norm(poses.position[sel] - p, axis=1) * 1e3).tolist(),
                  "rotation_deg": ang.tolist()}
    return out


def decoder_figures(stats: dict) -> dict:
    """The decoder's counters as figures, and the pulses none of the partition counters took."""
    figs = {f"decoder.{k}": int(v) for k, v in stats.items()}
    figs["decoder.uncounted"] = int(stats["pulses_in"]) - sum(int(stats[k]) for k in STATS_PARTITION)
    return figs


def _run_twin(case: Case, work: Path) -> tuple[dict, dict]:
    scene = _scene(case)
    faults = twin.Faults(**{k: v for k, v in case.faults.items() if k not in RECORD_FAULTS})
    cap, dec, truth, sim, _ = capture_and_decode(
        scene, case.seconds, case.seed, work, case.name, jig_pose=case.jig_pose,
        start_time_s=case.start_s, faults=faults, edit=_record_edit(case))
    figs: dict = {}
    n_sweeps = int(np.count_nonzero(sim.pulse_truth["kind"] == twin.KINDS.index("sweep")))
    n_angles = int(len(dec.angles.angle))
    err = angle_errors(dec.angles, truth, sim)
    figs.update(sweeps_simulated=n_sweeps, angles_decoded=n_angles,
                angles_fraction=n_angles / n_sweeps if n_sweeps else None,
                angles_wrong=int(np.sum(np.abs(err) > reg.WRONG_ANGLE_RAD)),
                angle_error_max_urad=float(np.max(np.abs(err)) * 1e6) if n_angles else None,
                angle_error_rms_urad=float(np.sqrt(np.mean(err ** 2)) * 1e6) if n_angles else None)
    figs.update(decoder_figures(dec.stats))

    rig = cap.rig
    stations, _ = stations_with_ootx(cap.stations, dec.ootx)
    groups = group_measurements(dec.angles, rig, cap.stations, source=case.name)
    cpu = time.process_time()
    if case.stage == "track":
        poses = _track_poses(case, cap, dec, rig, stations)
    else:
        poses = estimate_nodes(groups, rig, stations, solver=case.solver,
                               sigma_deg=case.sigma_deg, calibrated=case.calibrated,
                               prior=_prior(case))
    cpu = time.process_time() - cpu
    figs["estimate_realtime_factor"] = cpu / case.seconds

    sigma_true = scene.noise.sweep_angle_sigma_rad
    unc = Uncertainty(rig, stations, sigma_true, masks_of(groups), case.calibrated,
                      source="the twin's angle noise; the estimator's rig and stations")
    sc = score(poses, truth, unc)
    figs.update(score_figures(sc))
    ok_all = poses.status == "ok"
    total_wrong = 0
    for n in case.nodes:
        rows = poses.node == n
        ok = rows & ok_all
        wrong = _confident_wrong(poses, truth, ok)
        total_wrong += wrong
        figs[f"{n}.confident_wrong"] = wrong
        figs[f"{n}.confident_wrong_fraction"] = wrong / int(ok.sum()) if ok.any() else 0.0
        if not rows.any():       # a node with no measurement at all: its score figures are null
            for k in reg.NODE_FIGURES:
                figs.setdefault(f"{n}.{k}", 0 if k in ("estimates", "ok", "failed") else None)
    figs["estimates"] = int(len(poses))
    figs["ok_fraction"] = float(ok_all.mean()) if len(poses) else 0.0
    figs["confident_wrong"] = total_wrong
    figs["confident_wrong_fraction"] = total_wrong / int(ok_all.sum()) if ok_all.any() else 0.0
    return figs, _series(poses, truth)


def _run_libsurvive(case: Case) -> tuple[dict, dict]:
    """A real recording: our decoder against libsurvive's angles and, with poses, our poses
    (lhtwin estimate on the imported angles) against libsurvive's (compare-libsurvive --poses)."""
    r = compare_recording(case.recording, case.device, poses=case.poses)
    figs = decoder_figures(r["stats"])
    us = lambda x: None if x is None or not math.isfinite(x) else float(x) * 1e6
    figs.update({"libsurvive.reference": r["n_reference"], "libsurvive.decoded": r["n_decoded"],
                 "libsurvive.matched_fraction": r["matched_fraction"],
                 "libsurvive.reference_unmatched": r["n_reference_unmatched"],
                 "libsurvive.decoded_conflicting": r["n_decoded_conflicting"],
                 "libsurvive.decoded_extra": r["n_decoded_extra"],
                 "libsurvive.max_abs_diff_urad": us(r["max_abs_diff_rad"]),
                 "libsurvive.median_abs_diff_urad": us(r["median_abs_diff_rad"]),
                 "libsurvive.ootx_stations": sum(1 for o in r["ootx"].values() if o)})
    if case.poses:
        p = r["poses"]
        figs.update({"libsurvive.pose_coverage": p.get("coverage"),
                     "libsurvive.pose_ok_fraction": p["ours_ok"] / p["ours_total"]
                     if p.get("ours_total") else None,
                     "libsurvive.pose_position_diff_median_mm": p.get("median_position_diff_mm"),
                     "libsurvive.pose_position_diff_p95_mm": p.get("p95_position_diff_mm"),
                     "libsurvive.pose_orientation_diff_median_deg":
                         p.get("median_orientation_diff_deg"),
                     "libsurvive.pose_orientation_diff_p95_deg": p.get("p95_orientation_diff_deg")})
    return figs, {}


def _finite(v):
    """A figure's value as JSON can hold it: NaN and infinities are null (no value)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def run_case(case: Case) -> dict:
    """One case, whole chain; never raises: an exception is the case's error (reported,
    the case fails).  Pure in its inputs (the seed is the case's), so it runs the same in
    this process and on any Dask worker."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        if case.kind == reg.LIBSURVIVE:
            figs, series = _run_libsurvive(case)
        else:
            with tempfile.TemporaryDirectory(prefix=f"lhtwin-validate-{case.name}-") as work:
                figs, series = _run_twin(case, Path(work))
        error = None
        figs = {k: _finite(v) for k, v in figs.items()}
    except Exception as e:          # noqa: BLE001 - a failing case must not stop the suite
        figs, series = {}, {}
        error = f"{type(e).__name__}: {e}\n" + traceback.format_exc(limit=6)
    return {"name": case.name, "figures": figs, "series": series, "error": error,
            "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


# ---------------------------------------------------------------- judging
def _fmt(v, missing: str = "null") -> str:
    return missing if v is None else f"{v:.6g}"


def _expand(name: str, nodes: list) -> list[str]:
    """A threshold's figure name -> the figures it checks (*.FIGURE: one per node)."""
    if name.startswith("*."):
        return [f"{n}.{name[2:]}" for n in nodes]
    return [name]


def check_thresholds(case: Case, figures: dict) -> list[dict]:
    """Every [case.max] / [case.min] threshold that fails, as {group, figure, value, limit,
    message}."""
    out = []
    for group, table in (("max", case.max), ("min", case.min)):
        for pattern, limit in table.items():
            for name in _expand(pattern, case.nodes):
                v = figures.get(name)
                bad = v is None or (v > limit if group == "max" else v < limit)
                if bad:
                    msg = (f"{name} has no value (threshold {group} {limit:g})" if v is None else
                           f"{name} = {_fmt(v)}, {'above' if group == 'max' else 'below'} the "
                           f"threshold {group} {limit:g}")
                    out.append({"group": group, "figure": name, "value": v, "limit": limit,
                                "message": f"{case.name}: {msg}"})
    return out


def worsening(fig: reg.Figure, value, base) -> float:
    """How much worse value is than base in the figure's direction (negative: better)."""
    if fig.direction == reg.HIGHER:
        return base - value
    if fig.direction == reg.ZERO:
        return abs(value) - abs(base)
    return value - base


def check_baseline(suite: Suite, case: Case, figures: dict, base: dict | None) -> tuple[list, list]:
    """Figures worse than the baseline by more than the suite's tolerance (failures), and the
    figures the baseline does not have (notes)."""
    if base is None:
        return [], ["case not in the baseline"]
    fails, notes = [], sorted(set(figures) - set(base))
    for name, b in base.items():
        try:
            fig = reg.figure_of(name)
        except KeyError:
            notes.append(f"{name}: in the baseline, no longer a figure")
            continue
        key = name if name in reg.CASE_FIGURES else name.partition(".")[2]
        tol = suite.figure_tolerance.get(key)
        if fig.direction == reg.NONE or (tol is None and not fig.baseline):
            continue
        tol = tol or suite.tolerance
        v = figures.get(name)
        if b is None:
            continue
        if v is None:
            fails.append({"group": "baseline", "figure": name, "value": None, "limit": b,
                          "message": f"{case.name}: {name} has no value, the baseline has "
                                     f"{_fmt(b)}"})
            continue
        worse, allowed = worsening(fig, v, b), tol.allowed(b)
        if worse > allowed + 1e-12 * max(1.0, abs(b)):
            fails.append({"group": "baseline", "figure": name, "value": v, "limit": b,
                          "message": f"{case.name}: {name} = {_fmt(v)}, worse than the baseline "
                                     f"{_fmt(b)} by {worse:.3g} ({fig.direction} is better; "
                                     f"tolerance {allowed:.3g} = absolute {tol.absolute:g} + "
                                     f"relative {tol.relative:g})"})
    return fails, notes


# ---------------------------------------------------------------- the suite run
@dataclass
class SuiteResult:
    suite: Suite
    results: list[dict]            # run_case's, in case order
    verdicts: dict                 # name -> {"passed", "failed", "groups", "baseline_notes"}
    baseline: str | None
    wall_s: float

    @property
    def passed(self) -> bool:
        return all(v["passed"] for v in self.verdicts.values())

    def failures(self) -> list[str]:
        return [f["message"] for v in self.verdicts.values() for f in v["failed"]]


def read_baseline(path) -> dict:
    """A baseline file -> {case: {figure: value}}.  Raises InputError."""
    doc = config.read_document(path)
    if doc.get("format") != "lhtwin-validation-baseline" or not isinstance(doc.get("cases"), dict):
        raise InputError(path, "format", "not a validation baseline (lhtwin validate "
                         "--write-baseline writes one)")
    out = {}
    for name, c in doc["cases"].items():
        if not isinstance(c, dict) or not isinstance(c.get("figures"), dict):
            raise InputError(path, f"cases.{name}.figures", "expected a table of figures")
        out[name] = c["figures"]
    return out


def run_suite(suite: Suite, *, client=None, baseline: dict | None = None,
              baseline_path: str | None = None, progress=None) -> SuiteResult:
    t0 = time.perf_counter()
    results = fan_out(run_case, suite.cases, client=client, progress=progress)
    verdicts = {}
    for case, r in zip(suite.cases, results):
        groups = (["max"] if case.max else []) + (["min"] if case.min else []) \
            + (["baseline"] if baseline is not None else [])
        if r["error"]:
            failed = [{"group": "run", "figure": None, "value": None, "limit": None,
                       "message": f"{case.name}: the case did not run: "
                                  f"{r['error'].splitlines()[0]}"}]
            notes = []
        else:
            failed = check_thresholds(case, r["figures"])
            notes = []
            if baseline is not None:
                bf, notes = check_baseline(suite, case, r["figures"], baseline.get(case.name))
                failed += bf
        verdicts[case.name] = {"passed": not failed, "failed": failed, "groups": groups or ["run"],
                               "baseline_notes": notes}
    return SuiteResult(suite, results, verdicts, baseline_path, time.perf_counter() - t0)

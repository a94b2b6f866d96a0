"""One layout's coverage and precision over the motions' samples, many layouts at a time.

Per motion the body is sampled once at sample_hz (twin.coverage.body_samples); per layout
twin.coverage.LayoutCaster.reach gives, per sample, which photodiodes each station's rotors
reach, and per node and sample:
- **determinable**: the estimator's rank test on the angles reached, at the true pose
  (experiments.occlusion.rank_test: >= 6 angles and scaled singular value ratio >=
  estimator.api.RANK_RTOL), the definition of `lhtwin occlusion`;
- **CRLB**: inv(J^T J) sigma^2 over the angles reached, J the estimator's MeasurementModel
  Jacobian at the true pose, sigma the scene's sweep angle noise (the Fisher information of
  estimator/uncertainty.py and evaluation/score.py).  Position precision = sqrt(trace of the
  position block) in mm, orientation = sqrt(trace of the rotation block) in degrees (the
  1-sigma 3-D error, the same at every pose, unlike per-Euler-angle sigmas);
- **longest blind**: the longest run of samples in which the node is not determinable
  (experiments.occlusion.longest_blind on the sample times).
Aggregates: determinable_fraction over all node-samples of all motions (and per motion: the
score's coverage term averages these with the motions' weights); median and 95th
percentile of the CRLBs over the determinable node-samples; longest_blind_s over nodes and
motions; the score is problem.Weights' formula.

The stations are the layout's nominal poses with the calibration the scene's noise model
believes (twin.world.believed_stations): the plan is scored as surveyed, without drawn errors.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lighthouse import config
from lighthouse.config import Noise, Station
from lighthouse.errors import InputError

from ..occlusion import longest_blind, rank_test
from .layout import decode
from .problem import Problem, Weights

METRIC_KEYS = ("score", "determinable_fraction", "median_position_crlb_mm",
               "p95_position_crlb_mm", "median_orientation_crlb_deg", "longest_blind_s")


@dataclass
class NodeSamples:
    """One layout, one motion, one node: per sample."""
    determinable: np.ndarray       # (n,) bool
    position_mm: np.ndarray        # (n,) CRLB position sigma (inf: not determinable)
    orientation_deg: np.ndarray    # (n,)
    mask: np.ndarray               # (n, P, S, 2) angles reached


def crlb_sigmas(jac: np.ndarray, mask: np.ndarray, ok: np.ndarray, sigma_rad: float):
    """jac (n, P, S, 2, 6), mask (n, P, S, 2), ok (n,) -> position sigma (mm) and orientation
    sigma (deg) per sample from the CRLB over the angles present (inf where not ok)."""
    n = len(mask)
    pos, ori = np.full(n, np.inf), np.full(n, np.inf)
    if ok.any():
        j = (jac[ok] * mask[ok][..., None]).reshape(int(ok.sum()), -1, 6)
        cov = np.linalg.inv(np.swapaxes(j, 1, 2) @ j) * sigma_rad ** 2
        d = np.clip(np.einsum("nii->ni", cov), 0.0, None)
        pos[ok] = 1e3 * np.sqrt(d[:, :3].sum(axis=1))
        ori[ok] = np.degrees(np.sqrt(d[:, 3:].sum(axis=1)))
    return pos, ori


def score_of(m: dict, w: Weights) -> float:
    """problem.Weights' formula on a metrics dict (inf precision: the full penalty)."""
    def sat(v, ref):
        return 1.0 if not np.isfinite(v) else v / (v + ref)
    return float(w.determinable * m["coverage"]
                 - w.blind * sat(m["longest_blind_s"], w.blind_ref_s)
                 - w.position * sat(m["p95_position_crlb_mm"], w.position_ref_mm)
                 - w.orientation * sat(m["p95_orientation_crlb_deg"], w.orientation_ref_deg))


def _stat(v: np.ndarray, q: float) -> float:
    return float(np.percentile(v, q)) if len(v) else float("inf")


class Evaluator:
    """The problem's scene, motions and body samples, ready to score layouts."""

    def __init__(self, problem: Problem, scene: config.Scene | None = None, motions=None):
        """scene, motions: in place of the problem's (tests): a Scene, and a list of
        (motion, seconds), motion anything with name and qpos(model, times)."""
        from twin.coverage import LayoutCaster, body_samples
        from twin.motion import load_model, load_motion

        self.problem = problem
        self.scene = scene or config.load_scene(problem.scene)
        if len(self.scene.stations) < problem.n_stations:
            raise InputError(problem.path, "problem.stations",
                             f"{problem.n_stations} stations, but the scene "
                             f"{Path(self.scene.path).name} has {len(self.scene.stations)} "
                             "to take names, indices and calibration from")
        self.templates = self.scene.stations[:problem.n_stations]
        noise = self.scene.noise
        self.sigma_rad = noise.sweep_angle_sigma_rad or Noise().sweep_angle_sigma_rad
        self.rig = self.scene.rig
        if motions is None:
            motions = []
            for spec in problem.motions:
                motion = load_motion(spec.path)
                motions.append((motion, spec.seconds if spec.seconds is not None
                                else motion.duration_s))
        self.motions = []      # (name, seconds, BodySamples, LayoutCaster)
        for motion, seconds in motions:
            seconds = float(seconds)
            model = load_model(self.scene.mjcf, motion if getattr(motion, "props", None)
                               else None)
            n = max(1, int(np.floor(seconds * problem.sample_hz + 1e-9)))
            times = (np.arange(n) + 0.5) / problem.sample_hz
            self.motions.append((motion.name, seconds,
                                 body_samples(model, self.rig, motion, times),
                                 LayoutCaster(model, self.scene.optics)))
        self.node_names = [nd.name for nd in self.rig.nodes]

    # ------------------------------------------------------------------ layouts
    def believed(self, stations: list[Station]) -> list[Station]:
        from twin.world import believed_stations
        return believed_stations(stations, self.scene.noise)

    def node_samples(self, layouts: list[list[Station]]) -> list[dict]:
        """Per layout: {(motion, node): NodeSamples}."""
        from estimator import MeasurementModel

        layouts = [self.believed(st) for st in layouts]
        out = [dict() for _ in layouts]
        for name, _, smp, caster in self.motions:
            reach = caster.reach(smp, layouts)                      # per layout (n, S, 2, P)
            for li, stations in enumerate(layouts):
                for j, node in enumerate(self.rig.nodes):
                    pds = np.flatnonzero(smp.pd_node == j)
                    mask = np.ascontiguousarray(np.moveaxis(reach[li][..., pds], -1, 1))
                    model = MeasurementModel(node, stations)
                    _, jac = model.predict_with_jacobian(smp.node_pos[:, j], smp.node_rot[:, j])
                    _, ok, _ = rank_test(model, jac, mask)
                    pos, ori = crlb_sigmas(jac, mask, ok, self.sigma_rad)
                    out[li][(name, node.name)] = NodeSamples(ok, pos, ori, mask)
        return out

    def metrics(self, per: dict) -> dict:
        """A layout's metrics from node_samples' dict (METRIC_KEYS, the 95th percentile of
        the orientation CRLB and per node fraction and longest blind)."""
        ok_all, pos, ori, nodes, motions = [], [], [], {}, {}
        for name, seconds, smp, _ in self.motions:
            motions[name] = float(np.mean([per[(name, n)].determinable for n in self.node_names]))
            for node in self.node_names:
                ns = per[(name, node)]
                ok_all.append(ns.determinable)
                pos.append(ns.position_mm[ns.determinable])
                ori.append(ns.orientation_deg[ns.determinable])
                b = longest_blind(smp.times, ns.determinable, seconds)
                d = nodes.setdefault(node, {"determinable": 0, "samples": 0, "longest_blind_s": 0.0})
                d["determinable"] += int(ns.determinable.sum())
                d["samples"] += len(ns.determinable)
                d["longest_blind_s"] = max(d["longest_blind_s"], b)
        ok_all = np.concatenate(ok_all)
        pos, ori = np.concatenate(pos), np.concatenate(ori)
        m = {"determinable_fraction": float(ok_all.mean()) if len(ok_all) else 0.0,
             "median_position_crlb_mm": _stat(pos, 50), "p95_position_crlb_mm": _stat(pos, 95),
             "median_orientation_crlb_deg": _stat(ori, 50),
             "p95_orientation_crlb_deg": _stat(ori, 95),
             "longest_blind_s": max(d["longest_blind_s"] for d in nodes.values()),
             "nodes": {n: {"determinable_fraction": d["determinable"] / max(d["samples"], 1),
                           "longest_blind_s": d["longest_blind_s"]} for n, d in nodes.items()},
             "motions": motions}
        w = np.array([spec.weight for spec in self.problem.motions] or [1.0] * len(motions))
        if len(w) != len(motions) or w.sum() <= 0:
            w = np.ones(len(motions))
        m["coverage"] = float(np.dot(w, list(motions.values())) / w.sum())
        m["score"] = score_of(m, self.problem.weights)
        return m

    def evaluate_stations(self, layouts: list[list[Station]]) -> list[dict]:
        return [self.metrics(per) for per in self.node_samples(layouts)]

    def evaluate_params(self, X: np.ndarray) -> list[dict]:
        """Unit-cube parameter rows -> metrics per row; an infeasible row (a station in a
        keep-out box) is not ray-cast: score -(sum of weights) - 1 - depth (m)."""
        decoded = [decode(self.problem, x, self.templates) for x in np.atleast_2d(X)]
        feasible = [st for st, depth in decoded if depth == 0.0]
        scored = iter(self.evaluate_stations(feasible)) if feasible else iter(())
        out = []
        for st, depth in decoded:
            if depth == 0.0:
                out.append(next(scored))
            else:
                out.append({"score": -self.problem.weights.total - 1.0 - depth,
                            "infeasible_depth_m": depth})
        return out


# ---------------------------------------------------------------- worker side
_EVALUATORS: dict[str, Evaluator] = {}


def evaluator_for(problem: Problem) -> Evaluator:
    """This process's Evaluator of the problem (built once per process: the body samples are
    computed on each worker from the problem file, deterministically)."""
    key = f"{problem.path}:{problem.digest}:{problem.sample_hz}:{problem.motions}"
    ev = _EVALUATORS.get(key)
    if ev is None:
        _EVALUATORS.clear()
        ev = _EVALUATORS[key] = Evaluator(problem)
    return ev


def evaluate_chunk(task) -> list[dict]:
    """(problem, X (k, d)) -> evaluate_params: the unit of work fanned out to workers."""
    problem, X = task
    return evaluator_for(problem).evaluate_params(X)


def warm(problem: Problem) -> int:
    """Build the worker's evaluator before the clock starts."""
    return len(evaluator_for(problem).motions)

"""`lhtwin place PROBLEM --out DIR`: search, then write the folder (docs/placement.md).

DIR/stations.toml        the best layout, a station file (lighthouse.config.load_stations)
DIR/baseline_stations.toml  the guideline layout, the same format
DIR/placement.json       {"baseline": L, "best": L, "layouts_evaluated", "layouts_per_minute",
                          "workers"}; L = METRIC_KEYS + "stations"
DIR/twin_check.json      the twin's own occlusion study (experiments.occlusion) of the
                          baseline and the best layout per motion: pose_determinable_fraction
DIR/precision_map.png    CRLB position precision over the capture volume, baseline and best
DIR/progress.png         score of every layout evaluated and the best so far
DIR/best_MOTION.rrd      rerun recording of the best layout with the body moving, per motion
An existing output file is never overwritten unless force.
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from estimator import MeasurementModel
from lighthouse import config
from lighthouse.errors import InputError
from lighthouse.formats import write_json
from twin.coverage import BodySamples
from twin.motion import load_motion
from visualisation.animation import write_outputs
from visualisation.png import save_figure

from ..fanout import cluster, n_workers
from ..occlusion import occlusion_animation, occlusion_study, rank_test
from .layout import guideline, yaw_tilt_deg
from .objective import METRIC_KEYS, Evaluator, crlb_sigmas, evaluator_for
from .problem import Problem, load_problem
from .search import best_stations, run_search

MAP_HEADINGS = 12          # body headings the precision map takes the median over
MAP_GRID = 33              # grid points per axis


def _finite(v):
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def layout_doc(metrics: dict, stations) -> dict:
    doc = {k: _finite(metrics.get(k, float("nan"))) for k in METRIC_KEYS}
    doc["stations"] = []
    for s in stations:
        yaw, tilt = yaw_tilt_deg(s)
        doc["stations"].append({"name": s.name, "index": s.index, **s.pose.to_dict(),
                                "heading_deg": yaw, "tilt_down_deg": tilt})
    return doc


# ---------------------------------------------------------------- precision map
def precision_map(ev: Evaluator, stations, n: int = MAP_GRID, headings: int = MAP_HEADINGS):
    """CRLB position sigma (mm) of the rig's first node, worn as in the first motion's first
    sample, at every point of a horizontal grid over the capture volume (at the height of
    that node's sample), the body turned to `headings` headings.  Free space: no body
    occludes here.  -> (xs (n,), ys (n,), median sigma over the determinable headings (n, n)
    [y, x] (NaN: none), fraction of headings determinable (n, n), z)."""
    from scipy.spatial.transform import Rotation

    vol = ev.problem.volume
    smp = ev.motions[0][2]
    node = ev.rig.nodes[0]
    z = float(smp.node_pos[0, 0, 2])
    R0 = smp.node_rot[0, 0]
    xs = np.linspace(vol.min_m[0], vol.max_m[0], n)
    ys = np.linspace(vol.min_m[1], vol.max_m[1], n)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)          # (G, 3)
    psi = 2 * np.pi * np.arange(headings) / headings
    rots = Rotation.from_euler("z", psi[:, None]).as_matrix() @ R0                 # (H, 3, 3)
    G, H = len(pts), headings
    pos = np.repeat(pts, H, axis=0)
    rot = np.tile(rots, (G, 1, 1))
    pdw = pos[:, None, :] + node.positions @ np.swapaxes(rot, 1, 2)
    pdn = node.normals @ np.swapaxes(rot, 1, 2)
    believed = ev.believed(stations)
    fake = BodySamples("map", np.zeros(len(pos)), np.zeros((len(pos), 0)), pos[:, None],
                       np.zeros((len(pos), 1, 4)), rot[:, None], pdw, pdn,
                       np.zeros(len(node.positions), int))
    _, _, reach = ev.motions[0][3].candidates(fake, believed)                        # (N, S, 2, P)
    mask = np.ascontiguousarray(np.moveaxis(reach, -1, 1))
    model = MeasurementModel(node, believed)
    _, jac = model.predict_with_jacobian(pos, rot)
    _, ok, _ = rank_test(model, jac, mask)
    sig, _ = crlb_sigmas(jac, mask, ok, ev.sigma_rad)
    sig = np.where(np.isfinite(sig), sig, np.nan).reshape(G, H)
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(sig, axis=1)
    frac = ok.reshape(G, H).mean(axis=1)
    return xs, ys, med.reshape(n, n), frac.reshape(n, n), z


def plot_precision_maps(ev: Evaluator, layouts: dict, path) -> None:
    """Per layout (columns): the median CRLB over the determinable headings (top) and the
    fraction of headings at which the node is determinable (bottom)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    maps = {k: precision_map(ev, st) for k, st in layouts.items()}
    vals = np.concatenate([m[2][np.isfinite(m[2])] for m in maps.values()])
    if not len(vals):
        vals = np.array([1.0])
    norm = LogNorm(vmin=float(vals.min()), vmax=max(float(vals.max()), float(vals.min()) * 1.01))
    p = ev.problem
    fig, axes = plt.subplots(2, len(maps), figsize=(6.2 * len(maps), 8.6), squeeze=False)
    for col, (name, (xs, ys, sig, frac, z)) in enumerate(maps.items()):
        for row, (data, kw, label) in enumerate((
                (sig, {"norm": norm, "cmap": "viridis_r"},
                 "CRLB position sigma (mm), median over determinable headings"),
                (frac, {"vmin": 0, "vmax": 1, "cmap": "magma"},
                 f"fraction of {MAP_HEADINGS} headings determinable"))):
            ax = axes[row, col]
            ax.set_facecolor("#bdbdbd")
            im = ax.pcolormesh(xs, ys, data, shading="nearest", **kw)
            (x0, y0, _), (x1, y1, _) = p.room.min_m, p.room.max_m
            ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k-", lw=1)
            for b in p.keep_out:
                ax.add_patch(plt.Rectangle(b.min_m[:2], b.max_m[0] - b.min_m[0],
                                           b.max_m[1] - b.min_m[1], fill=False, ls="--", ec="r"))
            for s in layouts[name]:
                q = s.pose.position
                f = s.pose.rotation.as_matrix()[:, 0]
                ax.plot(q[0], q[1], "ks")
                ax.annotate(f"{s.name} {q[2]:.1f} m", q[:2], textcoords="offset points",
                            xytext=(4, 4), fontsize=8)
                ax.arrow(q[0], q[1], 0.6 * f[0], 0.6 * f[1], head_width=0.1, color="k")
            ax.set_aspect("equal")
            ax.set_xlim(x0 - 0.3, x1 + 0.3)
            ax.set_ylim(y0 - 0.3, y1 + 0.3)
            ax.set_title(f"{name}, {ev.rig.nodes[0].name} node at z = {z:.2f} m", fontsize=9)
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    fig.suptitle("Over the capture volume, the body turned to every heading (free space: no "
                 "occlusion; grey: never determinable)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def plot_progress(h, baseline_score: float, path, optimiser: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = np.asarray(h.scores, float)
    fig, ax = plt.subplots(figsize=(8, 4))
    feasible = s > -1e9
    k = np.arange(1, len(s) + 1)
    lo = np.percentile(s, 2) if len(s) else 0
    ax.scatter(k, np.maximum(s, lo), s=4, alpha=0.4, label="layout (clipped below)")
    ax.plot(k, np.maximum.accumulate(s), "C1-", lw=2, label="best so far")
    ax.axhline(baseline_score, color="k", ls="--", label="guideline")
    ax.set_xlabel("layouts evaluated")
    ax.set_ylabel("score")
    ax.set_title(f"{optimiser} search: score of each layout ({int(feasible.sum())} evaluated)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


# ---------------------------------------------------------------- the twin's check
def twin_check(ev: Evaluator, layouts: dict, seed: int, rrd_dir: Path | None = None) -> dict:
    """The twin's own occlusion study (experiments.occlusion: every slot, drawn station and
    photodiode errors) of each layout per motion: pose_determinable_fraction, mean over
    nodes; with rrd_dir, a rerun recording of the 'best' layout per motion."""

    out = {}
    for name, st in layouts.items():
        scene = replace(ev.scene, stations=list(st))
        out[name] = {}
        for spec, (mname, seconds, _, _) in zip(ev.problem.motions, ev.motions):
            motion = load_motion(spec.path)
            res = occlusion_study(scene, motion, seconds, seed=seed)
            out[name][mname] = {n: r.pose_determinable_fraction for n, r in res.nodes.items()}
            out[name][mname]["mean"] = float(np.mean(list(out[name][mname].values())))
            if rrd_dir is not None and name == "best":
                write_outputs(occlusion_animation(res, scene, motion), rrd_dir / f"best_{mname}.rrd")
    return out


def outputs(out_dir: Path, problem: Problem) -> list[Path]:
    names = ["stations.toml", "baseline_stations.toml", "placement.json", "twin_check.json", "precision_map.png",
             "progress.png"] + [f"best_{spec.path.stem}.rrd" for spec in problem.motions]
    return [out_dir / n for n in names]


def run_place(problem_path, out_dir, *, workers: int | None = None, scheduler: str | None = None,
              seed: int = 0, budget: int = 2000, optimiser: str | None = None,
              force: bool = False, progress=None, quiet: bool = False) -> dict:
    """The whole command; raises InputError for a bad problem file or an output that exists."""

    problem = load_problem(problem_path)
    out_dir = Path(out_dir)
    targets = outputs(out_dir, problem)
    existing = [str(p) for p in targets if p.exists()]
    if existing and not force:
        raise InputError(existing[0], None, "exists: give --force to overwrite, or another --out")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out_dir, None, f"cannot create the output folder: {e}") from None

    ev = evaluator_for(problem)
    base = guideline(problem, ev.templates)
    base_m = ev.evaluate_stations([base])[0]
    with cluster(workers, scheduler) as client:
        nw = n_workers(client)
        h = run_search(problem, client=client, seed=seed, budget=budget, optimiser=optimiser,
                       progress=progress)
    best = best_stations(problem, h)
    best_m = ev.evaluate_stations([best])[0]
    beaten = best_m["score"] > base_m["score"]
    if not beaten:                                  # the search found nothing better
        best, best_m = base, base_m
    doc = {"baseline": layout_doc(base_m, base), "best": layout_doc(best_m, best),
           "layouts_evaluated": h.evaluated,
           "layouts_per_minute": 60.0 * h.evaluated / h.seconds if h.seconds > 0 else 0.0,
           "workers": nw}
    src = f"lhtwin place {problem.path.name} --seed {seed}: best of {h.evaluated} layouts " \
          f"(score {best_m['score']:.4f}, guideline {base_m['score']:.4f})"
    (out_dir / "stations.toml").write_text(config.stations_to_toml(best, src), encoding="utf-8")
    (out_dir / "baseline_stations.toml").write_text(
        config.stations_to_toml(base, f"the guideline layout of {problem.path.name} "
                                f"(score {base_m['score']:.4f})"), encoding="utf-8")
    write_json(out_dir / "placement.json", doc)
    layouts = {"baseline": base, "best": best}
    write_json(out_dir / "twin_check.json", twin_check(ev, layouts, seed, out_dir))
    plot_precision_maps(ev, {"guideline": base, "best": best}, out_dir / "precision_map.png")
    plot_progress(h, base_m["score"], out_dir / "progress.png",
                  optimiser or problem.search.optimiser)
    if not quiet:
        print(format_summary(doc, base_m, best_m))
        if not beaten:
            print("the search did not beat the guideline: best = the guideline layout")
        print("written: " + ", ".join(str(p) for p in targets))
    return doc


def format_summary(doc: dict, base_m: dict, best_m: dict) -> str:
    def fmt(v, f):
        return "-" if v is None or not math.isfinite(v) else format(v, f)
    rows = [("score", "score", ".4f"), ("determinable", "determinable_fraction", ".1%"),
            ("median pos CRLB mm", "median_position_crlb_mm", ".3f"),
            ("p95 pos CRLB mm", "p95_position_crlb_mm", ".3f"),
            ("median ori CRLB deg", "median_orientation_crlb_deg", ".3f"),
            ("p95 ori CRLB deg", "p95_orientation_crlb_deg", ".3f"),
            ("longest blind s", "longest_blind_s", ".2f")]
    lines = [f"{doc['layouts_evaluated']} layouts on {doc['workers']} worker(s), "
             f"{doc['layouts_per_minute']:.0f} per minute",
             f"{'':<20} {'guideline':>10} {'best':>10}"]
    lines += [f"{label:<20} {fmt(base_m.get(k), f):>10} {fmt(best_m.get(k), f):>10}"
              for label, k, f in rows]
    lines.append("per node (determinable, longest blind s):")
    for n in best_m["nodes"]:
        b, w = base_m["nodes"][n], best_m["nodes"][n]
        lines.append(f"  {n:<10} {b['determinable_fraction']:6.1%} {b['longest_blind_s']:5.2f}"
                     f"   ->  {w['determinable_fraction']:6.1%} {w['longest_blind_s']:5.2f}")
    return "\n".join(lines)

"""Text tables for the terminal, in the paper's layout."""
from __future__ import annotations

from evaluation.score import DOFS

# The seed paper's Table I (MAE) and Table II (standard deviation), single node, poses a-c.
PAPER_MAE = {"a": [18.9, 15.8, 17.9, 0.49, 1.85, 5.44],
             "b": [7.4, 26.1, 18.4, 0.91, 2.18, 3.31],
             "c": [6.9, 31.2, 16.2, 0.17, 0.74, 0.88]}
PAPER_STD = {"a": [0.3, 0.1, 0.1, 0.15, 0.35, 0.39],
             "b": [0.3, 0.2, 0.1, 0.18, 0.46, 0.88],
             "c": [0.4, 0.2, 0.2, 0.26, 0.74, 0.70]}
UNITS = ["mm"] * 3 + ["deg"] * 3
LABELS = ["X", "Y", "Z", "alpha", "beta", "gamma"]


def _fmt(v, unit):
    if v is None:
        return "-"
    return f"{v:.2f}{'mm' if unit == 'mm' else '°'}" if unit == "mm" else f"{v:.3f}°"


def paper_tables(table: dict) -> str:
    """table: {"a": {"X": {"mae_mm": ..}, ..}, ..} -> Tables I and II beside the paper's."""
    poses = list(table)
    lines = []
    for title, key, paper in (("TABLE I  mean absolute error (twin | paper)", "mae", PAPER_MAE),
                              ("TABLE II standard deviation (twin | paper)", "std", PAPER_STD)):
        lines.append(title)
        lines.append(f"{'':8}" + "".join(f"{'pose ' + p:>26}" for p in poses))
        for k, dof in enumerate(DOFS):
            unit = UNITS[k]
            cells = []
            for p in poses:
                ours = table[p][dof].get(f"{key}_{unit}")
                ref = paper.get(p, [None] * 6)[k] if p in paper else None
                ours_s = "-" if ours is None else (f"{ours:9.3f}")
                ref_s = "-" if ref is None else f"{ref:g}"
                cells.append(f"{ours_s} | {ref_s:>6} {unit:>3}")
            lines.append(f"{LABELS[k]:8}" + "".join(f"{c:>26}" for c in cells))
        lines.append("")
    lines.extend(crlb_table(table))
    return "\n".join(lines)


def _r(v, fmt="{:.3f}"):
    return "-" if v is None else fmt.format(v)


def crlb_table(table: dict) -> list[str]:
    """RMSE/CRLB and std/CRLB per DoF and pose, NEES mean (expected 6)."""
    poses = list(table)
    if not any(table[p][d].get("rmse_over_crlb") is not None for p in poses for d in DOFS):
        note = "no CRLB (noise-free run or no noise figure)"
        return [f"TABLE III error / CRLB: {note}", ""]
    lines = ["TABLE III error over the CRLB at the true pose (rmse/CRLB  std/CRLB; 1 = efficient)",
             f"{'':8}" + "".join(f"{'pose ' + p:>22}" for p in poses)]
    for k, dof in enumerate(DOFS):
        cells = [f"{_r(table[p][dof].get('rmse_over_crlb')):>9}  {_r(table[p][dof].get('std_over_crlb')):>9}"
                 for p in poses]
        lines.append(f"{LABELS[k]:8}" + "".join(f"{c:>22}" for c in cells))
    lines.append(f"{'NEES':8}" + "".join(f"{_r(table[p].get('nees_mean'), '{:.2f}'):>22}"
                                         for p in poses) + "   (expected 6)")
    lines.append("")
    return lines


def format_score(result: dict) -> str:
    lines = [f"{'node':12}{'ok':>6}{'fail':>6}  " + "".join(f"{d + ' mae':>12}{d + ' std':>12}" for d in LABELS)
             + f"{'rot. mae':>12}"]
    for node, r in result["nodes"].items():
        cells = []
        for k, dof in enumerate(DOFS):
            unit = UNITS[k]
            for key in ("mae", "std"):
                v = r[dof].get(f"{key}_{unit}")
                cells.append("-" if v is None else f"{v:.3f}{unit}")
        rot = (r.get("rotation") or {}).get("mae_deg")
        cells.append("-" if rot is None else f"{rot:.3f}deg")
        lines.append(f"{node:12}{r['ok']:>6}{r['failed']:>6}  " + "".join(f"{c:>12}" for c in cells))
    lines.append("rot. mae: the angle of R_est R_true^T (the Euler errors are not separable at "
                 "beta = +-90 deg)")
    lines.append("")
    lines.append(f"{'node':12}{'nees':>8}  " + "".join(f"{d + ' rmse/crlb':>18}{d + ' std/crlb':>18}"
                                                     for d in LABELS))
    for node, r in result["nodes"].items():
        cells = []
        for dof in DOFS:
            cells += [_r(r[dof].get("rmse_over_crlb")), _r(r[dof].get("std_over_crlb"))]
        lines.append(f"{node:12}{_r(r.get('nees_mean'), '{:.2f}'):>8}  "
                     + "".join(f"{c:>18}" for c in cells)
                     + (f"   ({r['crlb_note']})" if r.get("crlb_note") else ""))
    lines.append("")
    for node, r in result["nodes"].items():
        e = r.get("euclidean_mm") or {}
        if e.get("mean") is None:
            lines.append(f"{node:12}position error: no scored estimates")
            continue
        un = r.get("unscored") or {}
        lines.append(f"{node:12}position error mean {e['mean']:.3f} mm, median {e['median']:.3f} "
                     f"mm, max {e['max']:.3f} mm; jitter {_r(r.get('jitter_mm'), '{:.3f}')} mm; "
                     f"ok {r['ok_fraction']:.3f} of {r['estimates']} cycles; unscored: "
                     f"{un.get('outside_truth', 0)} outside the truth, {un.get('in_truth_gap', 0)} "
                     "in its gaps")
    reg = result.get("registration") or {}
    if reg.get("applied"):
        lines.append(f"world frames registered (Arun/Umeyama, {reg['pairs']} pairs): rotation "
                     f"wxyz {[round(v, 6) for v in reg['quat_wxyz']]}, translation "
                     f"{[round(v, 4) for v in reg['translation_m']]} m, rms {reg['rms_mm']:.3f} mm")
    if result.get("time_offset_s") is not None:
        lines.append(f"clocks aligned: truth time = pose time + {result['time_offset_s']:.6f} s")
    u = result.get("uncertainty") or {}
    if u and not u.get("available"):
        lines.append(f"CRLB ratios null: {u.get('reason')}")
    elif u:
        lines.append(f"CRLB at the true pose, angle noise {u.get('angle_noise_sigma_rad'):g} rad "
                     f"({u.get('source')})")
    return "\n".join(lines)

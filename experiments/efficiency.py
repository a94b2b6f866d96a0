"""Statistical efficiency of the estimator on the jig poses at realistic noise.

Two runs of the paper experiment (twin -> capture -> C decoder -> batched LM), `trials`
measurements per jig pose:
- angle noise only (paper --noise-only: 65 urad per angle and the 20 ns sync jitter, every
  other error source off): RMSE / CRLB per DoF, 1 for an unbiased efficient estimator;
- every error source (the default run): the station, rig and jig errors bias each pose by a
  constant, so the precision std / CRLB is the measure there.
The CRLB is at the true pose, for the twin's 65 urad, over the angles each measurement had
(evaluation.score).  Target: <= 1.05 averaged over the DoFs, none above 1.12.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lighthouse.formats import write_json
from evaluation.score import DOFS

from .paper import run_paper
from evaluation.report import LABELS

TARGET_MEAN, TARGET_MAX = 1.05, 1.12


def summarise(table: dict, key: str) -> dict:
    vals = {p: {d: table[p][d][key] for d in DOFS} for p in table}
    flat = np.array([v for p in vals for v in vals[p].values() if v is not None], float)
    per_pose_mean = {p: float(np.mean([v for v in vals[p].values()])) for p in vals}
    return {"per_pose": vals, "per_pose_mean": per_pose_mean,
            "mean": float(flat.mean()), "max": float(flat.max()),
            "nees_mean": {p: table[p]["nees_mean"] for p in table},
            "meets_target": bool(flat.mean() <= TARGET_MEAN and flat.max() <= TARGET_MAX)}


def run_efficiency(scene_path, *, trials: int = 1000, seed: int = 0, out_dir,
                   quiet: bool = False) -> dict:
    out = Path(out_dir)
    noise_only = run_paper(scene_path, measurements=trials, seed=seed, out_dir=out / "noise_only",
                           noise_only=True, quiet=True)
    default = run_paper(scene_path, measurements=trials, seed=seed, out_dir=out / "default",
                        quiet=True)
    result = {"trials_per_pose": trials, "seed": seed, "solver": "lm",
              "likelihood_sigma_deg": 2.5, "crlb_angle_noise_sigma_rad": 65e-6,
              "target": {"mean": TARGET_MEAN, "max": TARGET_MAX},
              "rmse_over_crlb_noise_only": summarise(noise_only, "rmse_over_crlb"),
              "std_over_crlb_default": summarise(default, "std_over_crlb")}
    write_json(out / "efficiency.json", result)
    if not quiet:
        print(format_efficiency(result))
        print(f"written: {out / 'efficiency.json'}")
    return result


def format_efficiency(result: dict) -> str:
    lines = [f"angle noise {result['crlb_angle_noise_sigma_rad']:g} rad (1 sigma, + 20 ns sync "
             f"jitter) in the twin; likelihood sigma {result['likelihood_sigma_deg']:g} deg, "
             "upright prior (zero at the jig poses); batched LM; CRLB at the true pose for "
             f"{result['crlb_angle_noise_sigma_rad']:g} rad", ""]
    for key, title in (("rmse_over_crlb_noise_only", "RMSE / CRLB, angle noise only"),
                       ("std_over_crlb_default", "std / CRLB, every error source")):
        s = result[key]
        poses = list(s["per_pose"])
        lines.append(f"{title} ({result['trials_per_pose']} measurements per pose)")
        lines.append(f"{'':8}" + "".join(f"{'pose ' + p:>10}" for p in poses))
        for k, d in enumerate(DOFS):
            lines.append(f"{LABELS[k]:8}" + "".join(f"{s['per_pose'][p][d]:10.3f}" for p in poses))
        lines.append(f"{'mean':8}" + "".join(f"{s['per_pose_mean'][p]:10.3f}" for p in poses))
        lines.append(f"{'NEES':8}" + "".join(f"{s['nees_mean'][p]:10.2f}" for p in poses))
        lines.append(f"all DoFs and poses: mean {s['mean']:.3f}, max {s['max']:.3f} "
                     f"(target <= {result['target']['mean']}, none above {result['target']['max']}): "
                     + ("met" if s["meets_target"] else "NOT met"))
        lines.append("")
    return "\n".join(lines)

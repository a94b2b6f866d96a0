"""The one registry of the figures a validation case reports (experiments/validation.py):
every name a suite's [case.max] / [case.min] may use, its unit, its direction (which way is
better, for the baseline comparison) and what it measures.  docs/validation.md's figure list
is generated from here (`python3 -m experiments.validation_figures --doc docs/validation.md`)
and tests/test_validation.py checks the doc lists them all.

Node figures are the per-node keys of `lhtwin score`'s JSON (evaluation/score.py), flattened
with dots (`X.mae_mm`, `rotation.rmse_deg`), plus the node's pipeline figures; in a suite they
are written `NODE.FIGURE` (`chest.rotation.rmse_deg`), or `*.FIGURE` for every node.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

from evaluation.score import DOFS, POSITION_DOFS
from lighthouse.firmware import STATS_FIELDS, STATS_PARTITION

LOWER, HIGHER, ZERO, NONE = "lower", "higher", "zero", "none"
DIRECTIONS = {LOWER: "lower is better", HIGHER: "higher is better",
              ZERO: "closer to zero is better", NONE: "a size, not a quality: not compared "
              "with the baseline"}
TWIN, LIBSURVIVE = "twin", "libsurvive"      # the case kinds


@dataclass(frozen=True)
class Figure:
    name: str
    direction: str
    unit: str
    doc: str
    node: bool = False                        # per node: NODE.name
    kinds: tuple[str, ...] = (TWIN,)
    baseline: bool = True                     # compared with the baseline unless the suite
                                              # gives it a tolerance ([tolerance.figures])
    deterministic: bool = True                # the same for a fixed seed (timings are not)


# What each decoder counter (lh_stats_t, lighthouse.firmware.STATS_FIELDS) means for quality:
# a drop or an error is lower-is-better, an output higher-is-better; the rest count the input
# (records, the injected noise the decoder rightly discards).
DECODER_DIRECTIONS = {
    "pulses_in": NONE, "bad_channel": LOWER, "late": LOWER, "reorder_overflow": LOWER,
    "noise": NONE, "ambient": NONE, "sync_copies": NONE, "flashes": HIGHER,
    "flashes_unplaced": LOWER, "sweeps_unlocked": LOWER, "sweeps_no_station": LOWER,
    "sweeps_outside": LOWER, "sweeps_ambiguous": LOWER, "angles_out": HIGHER,
    "frames_out": HIGHER, "frame_overflow": LOWER, "locks": NONE, "lock_losses": LOWER,
    "ootx_frames_ok": HIGHER, "ootx_crc_errors": LOWER, "ootx_framing_errors": LOWER,
    "sweeps_width": LOWER, "flashes_bad_code": LOWER, "ootx_aborted": LOWER,
    "angles_extrapolated": LOWER,
}

# A pose is confidently wrong (never acceptable, docs/validation.md) when it is "ok" and
# more than this far from the truth ...
CONFIDENT_WRONG_DEG = 10.0
# ... or more than this many of its own standard deviations (any DoF) from it.
CONFIDENT_WRONG_SIGMAS = 5.0
# A decoded angle is wrong when it is this far from the true angle: docs/faults.md bounds a
# right one by 6 sigma + 2 ticks (4.0e-4 rad), 7.5e-4 rad for a flash shifted by merged noise.
WRONG_ANGLE_RAD = 1e-3


def _score_node_figures() -> list[Figure]:
    """The per-node leaves of evaluation.score.score()'s JSON."""
    out = [Figure("estimates", NONE, "", "pose rows of the node (one per measurement or sample)",
                  node=True),
           Figure("ok", HIGHER, "", "pose rows with status ok", node=True),
           Figure("failed", LOWER, "", "pose rows without status ok", node=True),
           Figure("ok_fraction", HIGHER, "", "ok poses over pose rows", node=True),
           Figure("scored", NONE, "", "ok poses where the truth is valid (scored)", node=True),
           Figure("unscored.outside_truth", LOWER, "", "ok poses outside the truth's span",
                  node=True),
           Figure("unscored.in_truth_gap", LOWER, "", "ok poses in a gap of the truth", node=True),
           Figure("euclidean_mm.mean", LOWER, "mm", "mean Euclidean position error", node=True),
           Figure("euclidean_mm.median", LOWER, "mm", "median Euclidean position error",
                  node=True),
           Figure("euclidean_mm.max", LOWER, "mm", "largest Euclidean position error", node=True),
           Figure("jitter_mm", LOWER, "mm", "rms of the consecutive differences of the position "
                  "error (frame-to-frame noise)", node=True)]
    for dof in DOFS:
        u = "mm" if dof in POSITION_DOFS else "deg"
        out += [Figure(f"{dof}.mae_{u}", LOWER, u, f"mean absolute error of {dof} (Table I)",
                       node=True),
                Figure(f"{dof}.std_{u}", LOWER, u, f"standard deviation of the {dof} error "
                       "(Table II)", node=True),
                Figure(f"{dof}.rmse_{u}", LOWER, u, f"root mean square {dof} error", node=True),
                Figure(f"{dof}.bias_{u}", ZERO, u, f"mean {dof} error", node=True),
                Figure(f"{dof}.rmse_over_crlb", LOWER, "", f"{dof} RMSE over the CRLB sigma "
                       "(1: efficient)", node=True),
                Figure(f"{dof}.std_over_crlb", LOWER, "", f"{dof} error std over the CRLB sigma",
                       node=True),
                Figure(f"{dof}.crlb_{u}", NONE, u, f"the CRLB sigma of {dof} (the geometry's "
                       "bound, not the estimator's)", node=True)]
    out += [Figure("rotation.mae_deg", LOWER, "deg", "mean angle of R_est R_true^T", node=True),
            Figure("rotation.rmse_deg", LOWER, "deg", "rms angle of R_est R_true^T", node=True),
            Figure("rotation.max_deg", LOWER, "deg", "largest angle of R_est R_true^T", node=True),
            Figure("nees_mean", LOWER, "", "mean NEES with the Laplace covariance at the true "
                   "noise (6 expected)", node=True),
            Figure("crlb_estimates", NONE, "", "ok estimates the CRLB ratios use", node=True)]
    return out


def _pipeline_node_figures() -> list[Figure]:
    return [Figure("confident_wrong", LOWER, "", f"ok poses more than {CONFIDENT_WRONG_DEG:g} deg "
                   f"or {CONFIDENT_WRONG_SIGMAS:g} of their own standard deviations from the truth",
                   node=True),
            Figure("confident_wrong_fraction", LOWER, "", "confident_wrong over ok poses "
                   "(0 without ok poses)", node=True)]


def _case_figures() -> list[Figure]:
    both = (TWIN, LIBSURVIVE)
    out = [Figure("sweeps_simulated", NONE, "", "sweep records the twin emitted (truth kind "
                  "sweep)"),
           Figure("angles_decoded", HIGHER, "", "angles the C decoder emitted"),
           Figure("angles_fraction", HIGHER, "", "angles decoded over sweeps simulated"),
           Figure("angles_wrong", LOWER, "", f"decoded angles more than {WRONG_ANGLE_RAD:g} rad "
                  "from the true angle (the true geometry at the angle's time)"),
           Figure("angle_error_max_urad", LOWER, "urad", "largest |decoded - true| angle"),
           Figure("angle_error_rms_urad", LOWER, "urad", "rms of decoded - true angle"),
           Figure("estimates", NONE, "", "pose rows of every node"),
           Figure("ok_fraction", HIGHER, "", "ok poses over pose rows, every node"),
           Figure("confident_wrong", LOWER, "", "confidently wrong ok poses, every node"),
           Figure("confident_wrong_fraction", LOWER, "", "confident_wrong over ok poses, every "
                  "node (0 without ok poses)"),
           Figure("estimate_realtime_factor", LOWER, "", "CPU seconds of the estimate stage "
                  "(estimate or track) over the seconds of data", baseline=False,
                  deterministic=False)]
    out.append(Figure("decoder.uncounted", LOWER, "", "pulses_in minus the pulses the partition "
                      f"counters account for ({' + '.join(STATS_PARTITION)}; DECODER.md, "
                      "'Counters'): 0 when every drop is counted", kinds=both))
    for k in STATS_FIELDS:
        out.append(Figure(f"decoder.{k}", DECODER_DIRECTIONS[k], "",
                          f"the decoder's `{k}` counter (lh_stats_t, DECODER.md)", kinds=both))
    ls = (LIBSURVIVE,)
    out += [Figure("libsurvive.reference", NONE, "", "libsurvive's angles in the recording",
                   kinds=ls),
            Figure("libsurvive.decoded", NONE, "", "angles our decoder emitted", kinds=ls),
            Figure("libsurvive.matched_fraction", HIGHER, "", "libsurvive's angles we decoded "
                   "too (same sensor, station, axis, pulse)", kinds=ls),
            Figure("libsurvive.reference_unmatched", LOWER, "", "libsurvive's angles we did not "
                   "decode", kinds=ls),
            Figure("libsurvive.decoded_conflicting", LOWER, "", "our angles on a pulse libsurvive "
                   "gave another station or axis", kinds=ls),
            Figure("libsurvive.decoded_extra", NONE, "", "our angles libsurvive has none for "
                   "(before its lock)", kinds=ls),
            Figure("libsurvive.max_abs_diff_urad", LOWER, "urad", "largest |ours - libsurvive's| "
                   "over matched angles", kinds=ls),
            Figure("libsurvive.median_abs_diff_urad", LOWER, "urad", "median |ours - "
                   "libsurvive's|", kinds=ls),
            Figure("libsurvive.ootx_stations", HIGHER, "", "stations whose OOTX frame we decoded",
                   kinds=ls)]
    # pose agreement (a libsurvive case with poses = true): lhtwin estimate on the imported
    # angles against libsurvive's POSE lines (evaluation/libsurvive.py compare_poses)
    out += [Figure("libsurvive.pose_coverage", HIGHER, "", "libsurvive's pose times matched by an "
                   "ok pose of ours within a cycle", kinds=ls),
            Figure("libsurvive.pose_ok_fraction", HIGHER, "", "our ok poses over our pose rows",
                   kinds=ls),
            Figure("libsurvive.pose_position_diff_median_mm", LOWER, "mm", "median position "
                   "difference from libsurvive's pose (in its body frame)", kinds=ls),
            Figure("libsurvive.pose_position_diff_p95_mm", LOWER, "mm", "95th percentile position "
                   "difference", kinds=ls),
            Figure("libsurvive.pose_orientation_diff_median_deg", LOWER, "deg", "median "
                   "orientation difference", kinds=ls),
            Figure("libsurvive.pose_orientation_diff_p95_deg", LOWER, "deg", "95th percentile "
                   "orientation difference", kinds=ls)]
    return out


NODE_FIGURES: dict[str, Figure] = {f.name: f for f in _score_node_figures() + _pipeline_node_figures()}
CASE_FIGURES: dict[str, Figure] = {f.name: f for f in _case_figures()}
assert set(DECODER_DIRECTIONS) == set(STATS_FIELDS), "a decoder counter without a direction"


def lookup(name: str, nodes: list[str] | None = None) -> tuple[Figure, str | None]:
    """A figure name as a suite writes it -> (Figure, node or None: "*" for every node).
    Raises KeyError with the reason."""
    if name in CASE_FIGURES:
        return CASE_FIGURES[name], None
    node, _, rest = name.partition(".")
    if rest in NODE_FIGURES:
        if node != "*" and nodes is not None and node not in nodes:
            raise KeyError(f"no node {node!r} (nodes: {', '.join(nodes)}, or * for every node)")
        return NODE_FIGURES[rest], node
    raise KeyError("unknown figure (docs/validation.md lists every figure name)")


def figure_of(full_name: str) -> Figure:
    """The registry entry of a reported figure (`decoder.late`, `chest.X.mae_mm`)."""
    return lookup(full_name)[0]


def markdown() -> str:
    """The figure list of docs/validation.md."""
    def table(figs, prefix=""):
        rows = ["| figure | unit | direction | cases | what it is |", "|---|---|---|---|---|"]
        for f in figs.values():
            extra = "" if f.baseline else " Compared with the baseline only where " \
                "[tolerance.figures] names it (not deterministic)."
            rows.append(f"| `{prefix}{f.name}` | {f.unit} | {f.direction} | {', '.join(f.kinds)} "
                        f"| {f.doc}.{extra} |")
        return "\n".join(rows)
    return ("Case figures:\n\n" + table(CASE_FIGURES) + "\n\nNode figures (written `NODE.FIGURE`, "
            "or `*.FIGURE` for every node):\n\n" + table(NODE_FIGURES, "NODE.") + "\n")


BEGIN, END = "<!-- figures: begin (generated by experiments/validation_figures.py) -->", \
    "<!-- figures: end -->"


def doc_section(text: str) -> str:
    """The generated part of docs/validation.md."""
    if BEGIN not in text or END not in text:
        return ""
    return text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip("\n") + "\n"


def write_doc(path) -> None:
    """Regenerate the figure list between the markers of docs/validation.md."""
    from pathlib import Path
    path = Path(path)
    text = path.read_text()
    head, tail = text[:text.index(BEGIN) + len(BEGIN)], text[text.index(END):]
    path.write_text(head + "\n" + markdown() + tail)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--doc"] and len(sys.argv) == 3:
        write_doc(sys.argv[2])
    else:
        print(markdown())

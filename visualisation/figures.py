"""Figures: the paper's figs. 11 and 12 (estimated vs true body pose) and tracking error plots.

multinode_figures(result, out_dir): one PNG per motion of experiments.multinode's result; left
the mean estimated node poses as 5 cm x 5 cm boards (3D cuboids) and a stick figure built from
them (the chest node gives the upper body's orientation, the thigh and shank nodes the lower
limbs: each node pose composed with its fixed mounting on its segment, from the MuJoCo
model); right the true pose: the humanoid's body frames from MuJoCo forward kinematics at the
measurements' mean time, with the true boards.
tracking_figure(series, path): error against time, EKF and frame-by-frame MAP, per node,
shaded where the node is blind.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from lighthouse.geometry import quat_wxyz_to_rotation  # noqa: E402
from twin.motion import HUMANOID_XML, load_model, load_motion
from .png import save_figure  # noqa: E402

NODES = ("chest", "thigh_r", "shank_r", "thigh_l", "shank_l")
BOARD_HALF = (0.025, 0.025, 0.0015)        # humanoid.xml's node boards, m
COLOURS = {"chest": "tab:green", "thigh_r": "tab:red", "shank_r": "tab:orange",
           "thigh_l": "tab:blue", "shank_l": "tab:cyan"}


# ------------------------------------------------------------------ tracking plot
def tracking_figure(series: dict, path, title: str = "") -> Path:
    nodes = list(series)
    fig, axes = plt.subplots(len(nodes), 2, figsize=(13, 2.2 * len(nodes) + 0.8), sharex=True,
                             squeeze=False)
    for r, n in enumerate(nodes):
        s = series[n]
        t = np.asarray(s["t"])
        for c, (key_f, key_m, unit) in enumerate((("filter_pos_mm", "map_pos_mm", "mm"),
                                                  ("filter_rot_deg", "map_rot_deg", "deg"))):
            ax = axes[r, c]
            _shade(ax, t, np.asarray(s["blind"], bool))
            ax.semilogy(np.asarray(s["map_t"]), np.maximum(s[key_m], 1e-3), ".", ms=3,
                        color="tab:gray", label="frame-by-frame MAP")
            all_key = key_f.replace("filter_", "filter_") .replace("_mm", "_all_mm") \
                .replace("_deg", "_all_deg")
            if all_key in s:
                ax.semilogy(t, np.maximum(s[all_key], 1e-3), "--", lw=0.8, color="tab:purple",
                            label="EKF predicting while lost (not a pose)")
            ax.semilogy(t, np.maximum(s[key_f], 1e-3), "-", lw=1.2, color="tab:blue",
                        label="EKF (per sweep)")
            if c == 0:
                ax.semilogy(t, 3 * np.asarray(s["filter_sigma_mm"]), ":", lw=1,
                            color="tab:blue", label="EKF 3 sigma (position)")
            ax.set_ylabel(f"{n}\nerror, {unit}")
            ax.grid(True, which="major", alpha=0.3)
    axes[0, 0].set_title("position error (norm)")
    axes[0, 1].set_title("orientation error (angle)")
    for ax in axes[-1]:
        ax.set_xlabel("time, s")
    h, lab = axes[0, 0].get_legend_handles_labels()
    h.append(plt.Rectangle((0, 0), 1, 1, color="0.85"))
    lab.append("node blind (< 6 angles)")
    fig.legend(h, lab, loc="upper center", ncol=5, frameon=False, bbox_to_anchor=(0.5, 1.0))
    if title:
        fig.suptitle(title, y=0.965, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    return save_figure(fig, path)


def _shade(ax, t, blind):
    dt = np.median(np.diff(t)) if len(t) > 1 else 0.0
    i = 0
    while i < len(t):
        if blind[i]:
            j = i
            while j < len(t) and blind[j]:
                j += 1
            ax.axvspan(t[i] - dt / 2, t[j - 1] + dt / 2, color="0.85", lw=0)
            i = j
        else:
            i += 1


# ------------------------------------------------------------------ body figures
def _frame(pos, quat_wxyz):
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_rotation(np.asarray(quat_wxyz, float)).as_matrix()
    T[:3, 3] = pos
    return T


def _apply(T, p):
    return T[:3, :3] @ np.asarray(p, float) + T[:3, 3]


class Body:
    """The humanoid's kinematic tree (scenes/humanoid.xml via twin.motion.load_model)."""

    def __init__(self, motion_path=None):
        import mujoco
        self.mujoco = mujoco
        self.motion = load_motion(motion_path) if motion_path else None
        self.model = load_model(HUMANOID_XML, self.motion)
        self.data = mujoco.MjData(self.model)

    def local(self, body):
        """Pose of a body in its parent's frame (4x4)."""
        b = self.model.body(body)
        return _frame(b.pos, b.quat)

    def frames_at(self, t: float) -> dict:
        """World 4x4 frames of every body at time t of the motion."""
        if self.motion is not None:
            self.data.qpos[:] = self.motion.qpos(self.model, [t])[0]
        self.mujoco.mj_kinematics(self.model, self.data)
        out = {}
        for i in range(self.model.nbody):
            T = np.eye(4)
            T[:3, :3] = self.data.xmat[i].reshape(3, 3)
            T[:3, 3] = self.data.xpos[i]
            out[self.model.body(i).name] = T
        return out

    def segment_from_node(self, node_pose: np.ndarray, node: str) -> np.ndarray:
        """A segment's world frame from its node's world frame (the board's fixed mounting)."""
        return node_pose @ np.linalg.inv(self.local(f"node_{node}"))


def _board(ax, T, colour, alpha=0.75):
    hx, hy, hz = BOARD_HALF
    c = np.array([[sx * hx, sy * hy, sz * hz] for sz in (-1, 1) for sy in (-1, 1)
                  for sx in (-1, 1)])
    w = (T[:3, :3] @ c.T).T + T[:3, 3]
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    ax.add_collection3d(Poly3DCollection([w[f] for f in faces], facecolor=colour,
                                         edgecolor="k", linewidths=0.6, alpha=alpha))
    # the board's normal (node z), 6 cm
    tip = T[:3, 3] + 0.06 * T[:3, 2]
    ax.plot(*np.stack([T[:3, 3], tip]).T, color="k", lw=0.8)


def _line(ax, a, b, **kw):
    ax.plot(*np.stack([a, b]).T, **kw)


def stick_from_nodes(body: Body, node_poses: dict) -> tuple[list, dict]:
    """Segments [(a, b)] of the stick figure built from estimated node frames: thighs and
    shanks from their nodes (hip -> knee, knee -> ankle), the upper body (T12 -> neck base ->
    head, and the shoulder line) from the chest node's thorax frame; the pelvis joins the two
    estimated hip joints.  Returns (segments, joints)."""
    segs, joints = [], {}
    for side in ("r", "l"):
        th, sh = node_poses.get(f"thigh_{side}"), node_poses.get(f"shank_{side}")
        if th is not None:
            T = body.segment_from_node(th, f"thigh_{side}")
            joints[f"hip_{side}"] = T[:3, 3]
            joints[f"knee_{side}_from_thigh"] = _apply(T, body.model.body(f"shank_{side}").pos)
            segs.append((joints[f"hip_{side}"], joints[f"knee_{side}_from_thigh"]))
        if sh is not None:
            T = body.segment_from_node(sh, f"shank_{side}")
            joints[f"knee_{side}"] = T[:3, 3]
            joints[f"ankle_{side}"] = _apply(T, body.model.body(f"foot_{side}").pos)
            segs.append((joints[f"knee_{side}"], joints[f"ankle_{side}"]))
    if "hip_r" in joints and "hip_l" in joints:
        segs.append((joints["hip_r"], joints["hip_l"]))
        joints["pelvis"] = 0.5 * (joints["hip_r"] + joints["hip_l"])
    ch = node_poses.get("chest")
    if ch is not None:
        T = body.segment_from_node(ch, "chest")               # thorax frame
        t12 = T[:3, 3]
        neck = _apply(T, body.model.body("head").pos)
        head = _apply(T, body.model.body("head").pos + np.array([0, 0, 0.2]))
        sr = _apply(T, body.model.body("upper_arm_r").pos)
        sl = _apply(T, body.model.body("upper_arm_l").pos)
        segs += [(t12, neck), (neck, head), (sr, sl)]
        joints.update(t12=t12, neck=neck, head=head, shoulder_r=sr, shoulder_l=sl)
        if "pelvis" in joints:
            segs.append((joints["pelvis"], t12))
    return segs, joints


def stick_true(frames: dict) -> list:
    """The full stick figure of the true pose from the MuJoCo body frames."""
    p = {k: T[:3, 3] for k, T in frames.items()}
    head_top = _apply(frames["head"], [0, 0, 0.2])
    segs = [(p["pelvis"], p["thigh_r"]), (p["pelvis"], p["thigh_l"]),
            (p["pelvis"], p["thorax"]), (p["thorax"], p["head"]), (p["head"], head_top),
            (p["upper_arm_r"], p["upper_arm_l"])]
    for s in ("r", "l"):
        segs += [(p[f"thigh_{s}"], p[f"shank_{s}"]), (p[f"shank_{s}"], p[f"foot_{s}"]),
                 (p[f"foot_{s}"], p[f"toes_{s}"]),
                 (p[f"upper_arm_{s}"], p[f"forearm_{s}"]),
                 (p[f"forearm_{s}"], _apply(frames[f"forearm_{s}"], [0, 0, -0.2555]))]
    return segs


def _draw_body(ax, segs, boards, title, joints=None):
    for a, b in segs:
        _line(ax, a, b, color="0.2", lw=2.2, solid_capstyle="round")
    if joints:
        pts = np.array(list(joints.values()))
        ax.scatter(*pts.T, s=10, color="0.2", depthshade=False)
    for n, T in boards.items():
        _board(ax, T, COLOURS.get(n, "tab:green"))
    ax.set_title(title, fontsize=10)


def _setup(ax, centre, half=0.5, height=1.85):
    """Equal scale on all three axes (box aspect = the axis ranges)."""
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(0, height)
    ax.set_box_aspect((2 * half, 2 * half, height))
    ax.set_xlabel("x (forward), m", fontsize=8, labelpad=2)
    ax.set_ylabel("y (left), m", fontsize=8, labelpad=2)
    ax.set_zlabel("z, m", fontsize=8, labelpad=2)
    ax.tick_params(labelsize=7, pad=0)
    ax.set_xticks(np.round(np.arange(centre[0] - half, centre[0] + half + 1e-9, 0.25), 2))
    ax.set_yticks(np.round(np.arange(centre[1] - half, centre[1] + half + 1e-9, 0.25), 2))
    ax.view_init(elev=8, azim=-72)      # from the subject's right front, a little above


def body_figure(motion_path, t_s: float, estimated: dict, path, title: str = "",
                legend_note: str = "") -> Path:
    """estimated: node -> (position (3,), quat_wxyz (4,)) mean estimated poses; the true side
    is the motion at t_s.  Nodes without an estimate are listed as missing."""
    body = Body(motion_path)
    frames = body.frames_at(t_s)
    est = {n: _frame(p, q) for n, (p, q) in estimated.items()
           if p is not None and np.all(np.isfinite(p)) and np.all(np.isfinite(q))}
    segs_e, joints_e = stick_from_nodes(body, est)
    true_boards = {n: frames[f"node_{n}"] for n in NODES}
    fig = plt.figure(figsize=(10, 8))
    centre = np.round([frames["pelvis"][0, 3] + 0.1, frames["pelvis"][1, 3], 0], 1)
    missing = [n for n in NODES if n not in est]
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for a, b in stick_true(frames):      # the truth, faint, for comparison
        _line(ax, a, b, color="0.6", lw=1.0, ls=(0, (3, 3)), alpha=0.6)
    _draw_body(ax, segs_e, est, "estimated: mean node poses (boards) and the stick figure\n"
               "built from them (dashed: the truth)" + (f"\nno pose: {', '.join(missing)}" if missing else ""),
               joints_e)
    _setup(ax, centre)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    _draw_body(ax2, stick_true(frames), true_boards, "true pose (MuJoCo) and true boards")
    _setup(ax2, centre)
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLOURS[n]) for n in NODES]
    fig.legend(handles, NODES, loc="lower center", ncol=5, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    if legend_note:
        fig.text(0.5, 0.055, legend_note, ha="center", fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    return save_figure(fig, path)


def multinode_figures(result: dict, out_dir) -> list[Path]:
    """One PNG per motion of an experiments.multinode result (figs. 11 and 12)."""
    out = []
    for name, r in result["motions"].items():
        est = {}
        for n, d in r["nodes"].items():
            me = d["mean_estimate"]
            if d["ok"] and me["position_m"] is not None and None not in me["position_m"]:
                est[n] = (np.array(me["position_m"]), np.array(me["quat_wxyz"]))
        t = r["mean_time_s"] if r["mean_time_s"] is not None else r["start_time_s"]
        errs = ", ".join(
            f"{n} {d['position_error_mm']['mean_norm']:.0f} mm / "
            f"{d['rotation_error']['angle']['mae_deg']:.1f} deg"
            for n, d in r["nodes"].items() if d["ok"])
        fig_no = {"rest": "fig. 11", "right_leg_raise": "fig. 12"}.get(name, name)
        out.append(body_figure(
            r["motion_path"], t, est, Path(out_dir) / f"multinode_{name}.png",
            title=f"{name} ({fig_no}): {r['nodes']['chest']['measurements']} measurements, "
                  f"solver {result['solver']}",
            legend_note=f"mean error of the mean-estimate's measurements: {errs}"))
    return out

"""The validation report's per-case figure (lhtwin validate --report): left the error of every
node's ok poses over time (position and rotation), right the thresholded per-node figures as
bars with their limits."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from .png import save_figure  # noqa: E402


def case_figure(series: dict, bars: dict, path, title: str = "") -> Path:
    """series: node -> {"t", "position_mm", "rotation_deg"} (ok poses); bars: figure ->
    {"values": {node: value}, "limits": {"max NODE" | "min NODE": limit}}."""
    n_bars = max(1, len(bars))
    fig = plt.figure(figsize=(13, 2.6 * max(2, n_bars)))
    gs = fig.add_gridspec(max(2, n_bars), 2, width_ratios=[2.2, 1])
    ax_p, ax_r = fig.add_subplot(gs[0, 0]), None
    ax_r = fig.add_subplot(gs[1, 0], sharex=ax_p)
    for node, s in series.items():
        t = np.asarray(s["t"])
        ax_p.plot(t, s["position_mm"], ".", ms=3, label=node)
        ax_r.plot(t, s["rotation_deg"], ".", ms=3, label=node)
    ax_p.set_ylabel("position error (mm)")
    ax_r.set_ylabel("rotation error (deg)")
    ax_r.set_xlabel("time (s)")
    for ax in (ax_p, ax_r):
        ax.set_yscale("symlog", linthresh=1.0)
        ax.grid(alpha=0.3)
    if series:
        ax_p.legend(fontsize=7, ncol=min(5, len(series)), loc="upper right")
    for i, (name, b) in enumerate(sorted(bars.items())):
        ax = fig.add_subplot(gs[i, 1])
        nodes = list(b["values"])
        vals = [np.nan if b["values"][n] is None else b["values"][n] for n in nodes]
        ax.bar(range(len(nodes)), vals, color="tab:blue")
        for label, limit in b["limits"].items():
            kind, node = label.split(" ", 1)
            x = nodes.index(node)
            ax.hlines(limit, x - 0.4, x + 0.4, colors="tab:red" if kind == "max" else "tab:green",
                      linewidth=2)
        ax.set_xticks(range(len(nodes)), nodes, fontsize=7)
        ax.set_title(f"{name} (red: max, green: min)", fontsize=8)
    if not bars:
        ax = fig.add_subplot(gs[0, 1])
        ax.axis("off")
        ax.text(0.5, 0.5, "no per-node thresholds", ha="center", va="center")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=90)

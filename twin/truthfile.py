"""The pulse truth as an array that knows the rig's names, and its CSV sidecar.

`<capture stem>.pulses.csv` (design.md "Truth"): one row per pulse record in capture order,
index,rise_ticks,width_ticks,channel,kind,station,rotor,node,photodiode,t_true_s
with rise_ticks/width_ticks exactly as in the record (wrapped, saturated).
"""
from __future__ import annotations

import csv

import numpy as np

from lighthouse.files import atomic_write

from .board import board as board_constants
from .pulses import KINDS

COLUMNS = ["index", "rise_ticks", "width_ticks", "channel", "kind", "station", "rotor", "node",
           "photodiode", "t_true_s"]


class PulseTruth(np.ndarray):
    """A TRUTH_DTYPE structured array with the rig's node and photodiode names attached
    (node_names[i], pd_names[i][j]); slices and copies keep them."""

    def __array_finalize__(self, obj):
        self.node_names = getattr(obj, "node_names", [])
        self.pd_names = getattr(obj, "pd_names", [])


def attach_names(truth: np.ndarray, rig) -> PulseTruth:
    out = truth.view(PulseTruth)
    out.node_names = [n.name for n in rig.nodes]
    out.pd_names = [[p.name for p in n.photodiodes] for n in rig.nodes]
    return out


def write_pulse_truth(path, truth, counter_bits: int | None = None) -> None:
    """truth: SimResult.pulse_truth (or a SimResult)."""
    truth = getattr(truth, "pulse_truth", truth)
    bd = board_constants()
    mod = 1 << (counter_bits or bd.counter_bits)
    rise = truth["rise_ticks"] % mod
    width = np.minimum(truth["fall_ticks"] - truth["rise_ticks"], bd.width_max)
    nodes = getattr(truth, "node_names", []) or []
    pds = getattr(truth, "pd_names", []) or []
    with atomic_write(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for i, r in enumerate(truth):
            n, p = int(r["node"]), int(r["photodiode"])
            w.writerow([i, int(rise[i]), int(width[i]), int(r["channel"]), KINDS[r["kind"]],
                        int(r["station"]), int(r["rotor"]),
                        nodes[n] if n < len(nodes) else n,
                        pds[n][p] if n < len(pds) and p < len(pds[n]) else p,
                        f"{r['t_true']:.9f}"])

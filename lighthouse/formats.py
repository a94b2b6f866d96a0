"""The open text formats: angles, poses and ground-truth poses (CSV).

Layouts are in docs/formats.md.  Readers validate every row and name the file, the line and
the column on error; writers produce exactly what the readers accept.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

ANGLE_COLUMNS = ["cycle", "t_s", "station", "rotor", "photodiode", "angle_rad"]
POSE_COLUMNS = ["cycle", "t_s", "node", "status", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz",
                "n_angles", "rms_residual_rad"]
# rms of the fit's angle residuals (rad), written for every fitted row, ok or not; files
# written before it existed are read without it.
OPTIONAL_POSE_COLUMNS = ("rms_residual_rad",)
# Covariance of [x, y, z, rx, ry, rz] (position, then a world-frame rotation vector), the
# 21 upper-triangle entries row by row; optional columns.
COV_COLUMNS = [f"cov_{i}{j}" for i in range(6) for j in range(i, 6)]
TRUTH_COLUMNS = ["t_s", "node", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"]


def sidecar(path, suffix: str) -> Path:
    """A file's sidecar: out/run.lhc + '.truth.csv' -> out/run.truth.csv (docs/design.md)."""
    path = Path(path)
    return path.with_name(path.stem + suffix)


@dataclass
class AngleTable:
    cycle: np.ndarray       # (n,) int
    t_s: np.ndarray         # (n,) float
    station: np.ndarray     # (n,) str
    rotor: np.ndarray       # (n,) int 0/1
    photodiode: np.ndarray  # (n,) str "<node>/<photodiode>"
    angle: np.ndarray       # (n,) float rad

    def __len__(self):
        return len(self.cycle)


@dataclass
class PoseTable:
    cycle: np.ndarray
    t_s: np.ndarray
    node: np.ndarray
    status: np.ndarray
    position: np.ndarray  # (n, 3)
    quat_wxyz: np.ndarray  # (n, 4)
    n_angles: np.ndarray
    cov: np.ndarray | None = None  # (n, 6, 6)
    rms_residual_rad: np.ndarray | None = None  # (n,), NaN where no fit

    def __len__(self):
        return len(self.cycle)


def _open_rows(path: Path, required: list[str]):
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    f = path.open(newline="", encoding="utf-8")
    reader = csv.DictReader(row for row in f if not row.startswith("#"))
    if reader.fieldnames is None:
        f.close()
        raise InputError(path, None, "empty file: expected a CSV header")
    missing = [c for c in required if c not in reader.fieldnames]
    if missing:
        f.close()
        raise InputError(path, "header", f"missing column(s) {', '.join(missing)} "
                         f"(expected {','.join(required)})")
    return f, reader


def _cell(path, line, row, col, kind):
    v = row.get(col)
    if v is None or v == "":
        raise InputError(path, f"line {line}, column {col}", "empty")
    try:
        x = kind(v)
    except ValueError:
        raise InputError(path, f"line {line}, column {col}", f"not a {kind.__name__}: {v!r}") from None
    if kind is float and not math.isfinite(x):
        raise InputError(path, f"line {line}, column {col}", f"not finite: {v!r}")
    return x


def write_angles(path, table: AngleTable) -> None:
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(ANGLE_COLUMNS)
        for row in zip(table.cycle, table.t_s, table.station, table.rotor, table.photodiode,
                       table.angle):
            w.writerow([int(row[0]), f"{row[1]:.9f}", row[2], int(row[3]), row[4],
                        f"{row[5]:.9e}"])


def read_angles(path) -> AngleTable:
    f, reader = _open_rows(path, ANGLE_COLUMNS)
    cols = {k: [] for k in ANGLE_COLUMNS}
    with f:
        for line, row in enumerate(reader, start=2):
            cols["cycle"].append(_cell(path, line, row, "cycle", int))
            cols["t_s"].append(_cell(path, line, row, "t_s", float))
            cols["station"].append(row["station"] or "")
            rotor = _cell(path, line, row, "rotor", int)
            if rotor not in (0, 1):
                raise InputError(path, f"line {line}, column rotor", f"must be 0 or 1, got {rotor}")
            cols["rotor"].append(rotor)
            pd = row["photodiode"] or ""
            if "/" not in pd:
                raise InputError(path, f"line {line}, column photodiode",
                                 f"expected <node>/<photodiode>, got {pd!r}")
            cols["photodiode"].append(pd)
            cols["angle_rad"].append(_cell(path, line, row, "angle_rad", float))
    return AngleTable(np.array(cols["cycle"], dtype=np.int64), np.array(cols["t_s"]),
                      np.array(cols["station"], dtype=object), np.array(cols["rotor"], dtype=int),
                      np.array(cols["photodiode"], dtype=object), np.array(cols["angle_rad"]))


def write_poses(path, table: PoseTable) -> None:
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(POSE_COLUMNS + (COV_COLUMNS if table.cov is not None else []))
        iu = np.triu_indices(6)
        for i in range(len(table)):
            ok = table.status[i] == "ok"
            nums = [f"{v:.9f}" if ok else "" for v in (*table.position[i], *table.quat_wxyz[i])]
            rms = np.nan if table.rms_residual_rad is None else table.rms_residual_rad[i]
            row = [int(table.cycle[i]), f"{table.t_s[i]:.9f}", table.node[i], table.status[i],
                   *nums, int(table.n_angles[i]), "" if not np.isfinite(rms) else f"{rms:.6e}"]
            if table.cov is not None:
                row += [f"{v:.6e}" if ok else "" for v in table.cov[i][iu]]
            w.writerow(row)


def read_poses(path) -> PoseTable:
    f, reader = _open_rows(path, [c for c in POSE_COLUMNS if c not in OPTIONAL_POSE_COLUMNS])
    has_cov = all(c in reader.fieldnames for c in COV_COLUMNS)
    has_rms = "rms_residual_rad" in reader.fieldnames
    rows = []
    with f:
        for line, row in enumerate(reader, start=2):
            status = row["status"] or ""
            ok = status == "ok"
            nums = [_cell(path, line, row, c, float) if ok else np.nan
                    for c in ("x_m", "y_m", "z_m", "qw", "qx", "qy", "qz")]
            cov = None
            if has_cov:
                cov = [_cell(path, line, row, c, float) if ok else np.nan for c in COV_COLUMNS]
            rms = (_cell(path, line, row, "rms_residual_rad", float)
                   if has_rms and row["rms_residual_rad"] else np.nan)
            rows.append((_cell(path, line, row, "cycle", int), _cell(path, line, row, "t_s", float),
                         row["node"], status, nums, _cell(path, line, row, "n_angles", int), cov,
                         rms))
    n = len(rows)
    cov = None
    if has_cov:
        cov = np.zeros((n, 6, 6))
        iu = np.triu_indices(6)
        for i, r in enumerate(rows):
            cov[i][iu] = r[6]
            cov[i] = cov[i] + np.triu(cov[i], 1).T
    nums = np.array([r[4] for r in rows]).reshape(n, 7)
    return PoseTable(np.array([r[0] for r in rows], dtype=np.int64), np.array([r[1] for r in rows]),
                     np.array([r[2] for r in rows], dtype=object),
                     np.array([r[3] for r in rows], dtype=object), nums[:, :3], nums[:, 3:],
                     np.array([r[5] for r in rows], dtype=int), cov,
                     np.array([r[7] for r in rows], dtype=float))


@dataclass
class TruthTrack:
    """True poses of the nodes over time: per node, times (n,), positions (n,3), quats (n,4)
    (NaN where the truth has no orientation)."""

    nodes: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]


def write_truth(path, t_s: np.ndarray, names: list[str], positions: np.ndarray,
                quats: np.ndarray) -> None:
    """positions (n, k, 3), quats (n, k, 4) w-first, for the k nodes in names."""
    with Path(path).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(TRUTH_COLUMNS)
        for i, t in enumerate(t_s):
            for k, name in enumerate(names):
                w.writerow([f"{t:.9f}", name, *(f"{v:.9f}" for v in positions[i, k]),
                            *(f"{v:.9f}" for v in quats[i, k])])


def read_truth(path) -> TruthTrack:
    """Truth poses; the quaternion columns may be absent or empty (position-only truth, e.g.
    motion-capture markers): the quaternion is then NaN.  Raises InputError."""
    f, reader = _open_rows(path, TRUTH_COLUMNS[:5])
    quat_cols = [c for c in TRUTH_COLUMNS[5:] if c in reader.fieldnames]
    if quat_cols and len(quat_cols) != 4:
        f.close()
        raise InputError(path, "header", f"quaternion columns: give all of qw,qx,qy,qz or none "
                         f"(found {','.join(quat_cols)})")
    per: dict[str, list] = {}
    with f:
        for line, row in enumerate(reader, start=2):
            vals = [_cell(path, line, row, c, float) for c in TRUTH_COLUMNS[:5] if c != "node"]
            empty = [not (row.get(c) or "").strip() for c in quat_cols]
            if quat_cols and not all(empty):
                if any(empty):
                    raise InputError(path, f"line {line}, columns qw..qz",
                                     "give all four quaternion cells or none")
                q = np.array([_cell(path, line, row, c, float) for c in quat_cols])
                if abs(np.linalg.norm(q) - 1) > 1e-3:
                    raise InputError(path, f"line {line}, columns qw..qz", "not a unit quaternion")
            else:
                q = np.full(4, np.nan)
            per.setdefault(row["node"], []).append(vals + list(q))
    if not per:
        raise InputError(path, None, "no rows")
    nodes = {}
    for name, rows in per.items():
        a = np.array(rows)
        order = np.argsort(a[:, 0], kind="stable")
        a = a[order]
        keep = np.append(np.diff(a[:, 0]) > 0, True)   # one sample per time: the last
        a = a[keep]
        nodes[name] = (a[:, 0], a[:, 1:4], a[:, 4:8])
    return TruthTrack(nodes)


def write_json(path, obj) -> None:
    Path(path).write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n", encoding="utf-8")

"""The open text formats: angles, poses and ground-truth poses (CSV).

Layouts are in docs/formats.md.  Readers validate every row and name the file, the line and
the column on error; writers produce exactly what the readers accept.
"""
from __future__ import annotations

import csv
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import limits
from .config import stations_to_dict
from .errors import InputError
from .files import atomic_write

ANGLE_COLUMNS = ["cycle", "t_s", "station", "rotor", "photodiode", "angle_rad"]
POSE_COLUMNS = ["cycle", "t_s", "node", "status", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz",
                "n_angles", "rms_residual_rad"]
# Columns a poses file may lack (files written before them): read as NaN.
OPTIONAL_POSE_COLUMNS = ["rms_residual_rad"]
# The per-sweep filter's (lhtwin track): the time of the sweep a pose row follows, after the
# covariance columns; absent from `lhtwin estimate`'s files.
SWEEP_TIME_COLUMN = "t_sweep_s"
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
    rms_residual_rad: np.ndarray | None = None  # (n,) NaN where unknown
    t_sweep: np.ndarray | None = None           # (n,) s, per-sweep poses only

    def __len__(self):
        return len(self.cycle)


def _read_csv(path, required: list[str]):
    """Every record of a CSV file at once: (header, [(physical line number, cells)], late).
    '#' lines are comments (skipped, but counted, so that line numbers are the ones an editor
    shows); blank records are skipped.  late: the InputError met part-way (bytes that are not
    UTF-8, a cell too long for the csv module, an unreadable file) after the records before it,
    else None: the caller raises it once those records are checked, as a line-by-line reader
    would.

    Raises InputError for a missing file, a missing header or column, or any error before
    the header."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:   # a spreadsheet's BOM is no column
            text = f.readlines()
    except (UnicodeDecodeError, OSError):   # read again line by line, to say where it stops
        text = None
    if text is not None:
        where = [i for i, t in enumerate(text, 1) if not t.startswith("#")]
        if len(where) == len(text):
            reader = csv.reader(text)
            return _csv_records(path, required, reader, lambda: reader.line_num)
        reader = csv.reader([text[i - 1] for i in where])
        return _csv_records(path, required, reader,
                            lambda: where[reader.line_num - 1] if reader.line_num else 0)
    line = [0]

    def lines(f):
        for t in f:
            line[0] += 1
            if not t.startswith("#"):
                yield t

    try:
        with path.open(newline="", encoding="utf-8-sig") as f:   # a spreadsheet's BOM is no column
            return _csv_records(path, required, csv.reader(lines(f)), lambda: line[0])
    except OSError as e:
        raise InputError(path, None, f"cannot read: {e.strerror or e}") from None


def _csv_records(path, required, reader, line):
    """_read_csv's work on a csv reader; line() the physical line it has read to."""
    header, rows, late = None, [], None
    try:
        header = next(reader, None)
        if header is None:
            raise InputError(path, None, "empty file: expected a CSV header")
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(path, f"line {line()} (header)", f"missing column(s) "
                             f"{', '.join(missing)} (expected {','.join(required)})")
        for cells in reader:
            if cells:
                rows.append((line(), cells))
    except UnicodeDecodeError as e:
        late = InputError(path, f"line {line() + 1}", f"not UTF-8 text (byte 0x{e.object[e.start]:02x})"
                          ": a CSV file of this project is UTF-8")
    except csv.Error as e:
        late = InputError(path, f"line {line()}", f"not CSV: {e}")
    except OSError as e:
        late = InputError(path, None, f"cannot read: {e.strerror or e}")
    if late is not None and header is None:
        raise late
    return header, rows, late


def _dict_rows(path, header: list[str], rows):
    """(line, {column: cell}) of _read_csv's records, as csv.DictReader makes them (a short
    record's missing cells None); raises InputError for a record with more cells than the
    header."""
    n_cols = len(header)
    for line, cells in rows:
        if len(cells) > n_cols:
            raise InputError(path, f"line {line}", f"{len(cells)} cells, the header has {n_cols}")
        row = dict(zip(header, cells))
        for k in header[len(cells):]:
            row[k] = None
        yield line, row


def _rows(path, required: list[str]):
    """(physical line number, row dict) of a CSV file (_read_csv, _dict_rows).

    Raises InputError for a missing file, bytes that are not UTF-8, a missing header or
    column, a cell too long for the csv module, or a row with more cells than the header."""
    header, rows, late = _read_csv(path, required)
    yield from _dict_rows(path, header, rows)
    if late is not None:
        raise late


def _cell(path, line, row, col, kind, lo=None, hi=None):
    """One cell as int or float (finite), within [lo, hi] where given."""
    where = f"line {line}, column {col}"
    v = row.get(col)
    if v is None or v == "":
        raise InputError(path, where, "empty")
    if len(v) > 64:   # no number of this project is longer; a long cell is not one
        raise InputError(path, where, f"not a {kind.__name__}: {len(v)} characters")
    try:
        x = kind(v)
    except ValueError:
        raise InputError(path, where, f"not a {kind.__name__}: {v!r}") from None
    if kind is float and not math.isfinite(x):
        raise InputError(path, where, f"not finite: {v!r}")
    if (lo is not None and x < lo) or (hi is not None and x > hi):
        raise InputError(path, where, f"{v} is outside [{lo:g}, {hi:g}]")
    return x


def _text(path, line, row, col) -> str:
    v = row.get(col)
    if not v:
        raise InputError(path, f"line {line}, column {col}", "empty")
    return v


#: Ranges of the columns (lighthouse/limits.py has the reasons).
CYCLE_MAX = 2**63 - 1
T_RANGE = (-limits.TIME_MAX_S, limits.TIME_MAX_S)
POS_RANGE = (-limits.ROOM_MAX_M, limits.ROOM_MAX_M)
N_ANGLES_MAX = 4 * limits.MAX_CHANNELS * limits.MAX_STATIONS


def write_angles(path, table: AngleTable) -> None:
    with atomic_write(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(ANGLE_COLUMNS)
        for row in zip(table.cycle, table.t_s, table.station, table.rotor, table.photodiode,
                       table.angle):
            w.writerow([int(row[0]), f"{row[1]:.9f}", row[2], int(row[3]), row[4],
                        f"{row[5]:.9e}"])


def read_angles(path) -> AngleTable:
    """The angles file; raises InputError naming the line and column of a bad cell, or two
    rows that give one angle (cycle, station, rotor, photodiode) twice.

    Parsed a column at a time (_angle_columns: start-up time of `lhtwin estimate`); a file
    any of whose cells fails those checks is read again cell by cell (_read_angles_rows, the
    reference: the same table, and the first bad cell's own message)."""
    header, rows, late = _read_csv(path, ANGLE_COLUMNS)
    table = None if late is not None else _angle_columns(header, rows)
    if table is None:
        table = _read_angles_rows(path, header, rows, late)
    _no_repeated_angle(path, table, np.array([line for line, _ in rows]))
    return table


def _read_angles_rows(path, header, rows, late=None) -> AngleTable:
    """read_angles one cell at a time (_cell, _text): raises InputError for the first bad
    cell, row by row, then for `late` (_read_csv)."""
    cols = {k: [] for k in ANGLE_COLUMNS}
    for line, row in _dict_rows(path, header, rows):
        cols["cycle"].append(_cell(path, line, row, "cycle", int, 0, CYCLE_MAX))
        cols["t_s"].append(_cell(path, line, row, "t_s", float, *T_RANGE))
        cols["station"].append(_text(path, line, row, "station"))
        cols["rotor"].append(_cell(path, line, row, "rotor", int, 0, 1))
        pd = row["photodiode"] or ""
        if "/" not in pd:
            raise InputError(path, f"line {line}, column photodiode",
                             f"expected <node>/<photodiode>, got {pd[:40]!r}")
        cols["photodiode"].append(pd)
        cols["angle_rad"].append(_cell(path, line, row, "angle_rad", float,
                                       -limits.ANGLE_MAX_RAD, limits.ANGLE_MAX_RAD))
    if late is not None:
        raise late
    return AngleTable(np.array(cols["cycle"], dtype=np.int64), np.array(cols["t_s"], dtype=float),
                      np.array(cols["station"], dtype=object), np.array(cols["rotor"], dtype=int),
                      np.array(cols["photodiode"], dtype=object),
                      np.array(cols["angle_rad"], dtype=float))


def _angle_columns(header, rows) -> AngleTable | None:
    """The angle table from whole columns (the same int() and float() as _cell, ranges
    compared in numpy), or None when any cell may be bad: at least as strict as
    _read_angles_rows, which then finds the cell and says what is wrong with it."""
    n_cols = len(header)
    if any(len(cells) != n_cols for _, cells in rows):
        return None
    col = {name: i for i, name in enumerate(header)}          # the last of a repeated name
    cells = list(zip(*(c for _, c in rows))) or [()] * n_cols
    get = {k: cells[col[k]] for k in ANGLE_COLUMNS}
    if any(len(v) and max(map(len, v)) > 64 for k, v in get.items()
           if k not in ("station", "photodiode")):
        return None                                           # _cell: "N characters"
    if "" in get["station"] or not all("/" in p for p in get["photodiode"]):
        return None
    try:
        cycle = list(map(int, get["cycle"]))
        rotor = list(map(int, get["rotor"]))
        t_s = np.array(list(map(float, get["t_s"])), dtype=float)
        angle = np.array(list(map(float, get["angle_rad"])), dtype=float)
    except ValueError:                                        # "" included
        return None
    if cycle and (min(cycle) < 0 or max(cycle) > CYCLE_MAX or min(rotor) < 0 or max(rotor) > 1):
        return None
    a_max = limits.ANGLE_MAX_RAD
    if not (np.isfinite(t_s).all() and np.isfinite(angle).all()
            and np.all((t_s >= T_RANGE[0]) & (t_s <= T_RANGE[1]))
            and np.all((angle >= -a_max) & (angle <= a_max))):
        return None
    return AngleTable(np.array(cycle, dtype=np.int64), t_s,
                      np.array(get["station"], dtype=object), np.array(rotor, dtype=int),
                      np.array(get["photodiode"], dtype=object), angle)


def _no_repeated_angle(path, table: AngleTable, lines: np.ndarray) -> None:
    """Raises InputError for the first row that gives an angle (cycle, station, rotor,
    photodiode) an earlier row gave."""
    keys = list(zip(table.cycle.tolist(), table.station.tolist(), table.rotor.tolist(),
                    table.photodiode.tolist()))
    if len(set(keys)) == len(keys):
        return
    seen = {}
    for b, k in enumerate(keys):
        a = seen.setdefault(k, b)
        if a != b:
            break
    same = table.angle[a] == table.angle[b]
    raise InputError(path, f"line {lines[b]}", f"repeats the angle of line {lines[a]} (cycle "
                     f"{table.cycle[a]}, {table.station[a]}, rotor {table.rotor[a]}, "
                     f"{table.photodiode[a]}){'' if same else ' with another value'}: "
                     "files concatenated or edited?")


def write_poses(path, table: PoseTable) -> None:
    with atomic_write(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(POSE_COLUMNS + (COV_COLUMNS if table.cov is not None else [])
                   + ([SWEEP_TIME_COLUMN] if table.t_sweep is not None else []))
        iu = np.triu_indices(6)
        rms = table.rms_residual_rad
        for i in range(len(table)):
            ok = table.status[i] == "ok"
            nums = [f"{v:.9f}" if ok else "" for v in (*table.position[i], *table.quat_wxyz[i])]
            r = np.nan if rms is None else float(rms[i])
            row = [int(table.cycle[i]), f"{table.t_s[i]:.9f}", table.node[i], table.status[i],
                   *nums, int(table.n_angles[i]), f"{r:.6e}" if math.isfinite(r) else ""]
            if table.cov is not None:
                row += [f"{v:.6e}" if ok else "" for v in table.cov[i][iu]]
            if table.t_sweep is not None:
                row.append(f"{table.t_sweep[i]:.9f}")
            w.writerow(row)


def read_poses(path) -> PoseTable:
    """The poses file; raises InputError naming the line and column of a bad cell (a
    position outside the room, a quaternion that is not a unit one)."""
    rows, rms, t_sweep = [], [], []
    has_cov = has_sweep = None
    for line, row in _rows(path, [c for c in POSE_COLUMNS if c not in OPTIONAL_POSE_COLUMNS]):
        if has_cov is None:
            has_cov = all(c in row for c in COV_COLUMNS)
            has_sweep = SWEEP_TIME_COLUMN in row
        status = _text(path, line, row, "status")
        ok = status == "ok"
        nums = [np.nan] * 7
        if ok:
            nums = [_cell(path, line, row, c, float, *POS_RANGE) for c in ("x_m", "y_m", "z_m")] \
                + [_cell(path, line, row, c, float, -1.0 - 1e-3, 1.0 + 1e-3)
                   for c in ("qw", "qx", "qy", "qz")]
            _unit_quaternion(path, line, nums[3:])
        cov = None
        if has_cov:
            cov = [_cell(path, line, row, c, float) if ok else np.nan for c in COV_COLUMNS]
        rows.append((_cell(path, line, row, "cycle", int, 0, CYCLE_MAX),
                     _cell(path, line, row, "t_s", float, *T_RANGE),
                     _text(path, line, row, "node"), status, nums,
                     _cell(path, line, row, "n_angles", int, 0, N_ANGLES_MAX), cov))
        rms.append(_cell(path, line, row, "rms_residual_rad", float, 0.0, math.pi)
                   if row.get("rms_residual_rad") else np.nan)
        if has_sweep:
            t_sweep.append(_cell(path, line, row, SWEEP_TIME_COLUMN, float, *T_RANGE))
    n = len(rows)
    cov = None
    if has_cov:
        cov = np.zeros((n, 6, 6))
        iu = np.triu_indices(6)
        for i, r in enumerate(rows):
            cov[i][iu] = r[6]
            cov[i] = cov[i] + np.triu(cov[i], 1).T
    nums = np.array([r[4] for r in rows], dtype=float).reshape(n, 7)
    return PoseTable(np.array([r[0] for r in rows], dtype=np.int64),
                     np.array([r[1] for r in rows], dtype=float),
                     np.array([r[2] for r in rows], dtype=object),
                     np.array([r[3] for r in rows], dtype=object), nums[:, :3], nums[:, 3:],
                     np.array([r[5] for r in rows], dtype=int), cov, np.array(rms, float),
                     np.array(t_sweep, float) if has_sweep else None)


def _unit_quaternion(path, line, q) -> None:
    norm = float(np.linalg.norm(q))
    if abs(norm - 1) > 1e-3:
        raise InputError(path, f"line {line}, columns qw..qz", f"not a unit quaternion "
                         f"(norm {norm:.4g})")


@dataclass
class TruthTrack:
    """True poses of the nodes over time: per node, times (n,), positions (n,3), quats (n,4)
    (NaN where the truth has no orientation)."""

    nodes: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]


def write_truth(path, t_s: np.ndarray, names: list[str], positions: np.ndarray,
                quats: np.ndarray) -> None:
    """positions (n, k, 3), quats (n, k, 4) w-first, for the k nodes in names."""
    with atomic_write(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(TRUTH_COLUMNS)
        for i, t in enumerate(t_s):
            for k, name in enumerate(names):
                w.writerow([f"{t:.9f}", name, *(f"{v:.9f}" for v in positions[i, k]),
                            *(f"{v:.9f}" for v in quats[i, k])])


def read_truth(path) -> TruthTrack:
    """Truth poses; the quaternion columns may be absent or empty (position-only truth, e.g.
    motion-capture markers): the quaternion is then NaN.  Raises InputError naming the line
    and column of a bad cell."""
    per: dict[str, list] = {}
    quat_cols = None
    for line, row in _rows(path, TRUTH_COLUMNS[:5]):
        if quat_cols is None:
            quat_cols = [c for c in TRUTH_COLUMNS[5:] if c in row]
            if quat_cols and len(quat_cols) != 4:
                raise InputError(path, "header", f"quaternion columns: give all of qw,qx,qy,qz "
                                 f"or none (found {','.join(quat_cols)})")
        vals = [_cell(path, line, row, "t_s", float, *T_RANGE)] \
            + [_cell(path, line, row, c, float, *POS_RANGE) for c in ("x_m", "y_m", "z_m")]
        empty = [not (row.get(c) or "").strip() for c in quat_cols]
        if quat_cols and not all(empty):
            if any(empty):
                raise InputError(path, f"line {line}, columns qw..qz",
                                 "give all four quaternion cells or none")
            q = np.array([_cell(path, line, row, c, float) for c in quat_cols])
            _unit_quaternion(path, line, q)
        else:
            q = np.full(4, np.nan)
        per.setdefault(_text(path, line, row, "node"), []).append(vals + list(q))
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


# ---------------------------------------------------------------- the poses' sidecar
def poses_meta_path(poses_path) -> Path:
    """out/run.poses.csv -> out/run.poses.meta.json"""
    return sidecar(poses_path, ".meta.json")


def write_poses_meta(poses_path, *, rig, stations, angles_path=None, angle_noise_sigma_rad=None,
                     likelihood_sigma_rad=None, solver=None, calibrated=True,
                     calibration_source=None, prior=None, extra=None) -> None:
    """The poses' sidecar: what `lhtwin score` needs for the CRLB, beside the poses: the rig and the stations the
    estimator used (with the calibration it used), the angles file (which angles each
    measurement had), the true angle noise when known (the twin's), the likelihood sigma of
    the covariance columns."""
    path = poses_meta_path(poses_path)
    ang = None
    if angles_path is not None:
        ang = os.path.relpath(os.path.abspath(angles_path), os.path.abspath(path.parent))
    write_json(path, {"format": "lhtwin-poses-meta", "rig": rig.to_dict(),
                      **stations_to_dict(stations), "angles": ang,
                      "angle_noise_sigma_rad": angle_noise_sigma_rad,
                      "likelihood_sigma_rad": likelihood_sigma_rad, "solver": solver,
                      "calibration_correction": bool(calibrated),
                      "calibration_source": calibration_source or {},
                      "prior": prior, **(extra or {})})


def write_json(path, obj) -> None:
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(json.dumps(obj, indent=2, sort_keys=False) + "\n")

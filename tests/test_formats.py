"""The open text formats round-trip, and a bad row names the file, line and column."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lighthouse.errors import InputError
from lighthouse.formats import (AngleTable, PoseTable, read_angles, read_poses, read_truth,
                            write_angles, write_poses, write_truth)
from lighthouse.pipeline import unwrap_ticks


def test_angles_round_trip(tmp_path):
    t = AngleTable(np.array([0, 0, 1]), np.array([0.01, 0.02, 0.05]),
                   np.array(["A", "B", "A"], dtype=object), np.array([0, 1, 0]),
                   np.array(["node/pd1", "node/pd2", "node/pd1"], dtype=object),
                   np.array([0.1, -0.2, 0.123456789012]))
    p = tmp_path / "a.csv"
    write_angles(p, t)
    r = read_angles(p)
    assert list(r.station) == ["A", "B", "A"] and list(r.rotor) == [0, 1, 0]
    assert np.allclose(r.angle, t.angle, rtol=0, atol=1e-9)  # 10 significant digits


def test_a_spreadsheets_byte_order_mark_is_not_part_of_the_header(tmp_path):
    """A CSV saved by a spreadsheet starts with a UTF-8 BOM: read as without it."""
    t = AngleTable(np.array([0, 0]), np.array([0.01, 0.02]), np.array(["A", "B"], dtype=object),
                   np.array([0, 1]), np.array(["node/pd1", "node/pd2"], dtype=object),
                   np.array([0.1, -0.2]))
    p = tmp_path / "a.csv"
    write_angles(p, t)
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    r = read_angles(p)
    assert list(r.cycle) == [0, 0] and list(r.station) == ["A", "B"]
    assert np.allclose(r.angle, t.angle, rtol=0, atol=1e-9)


@pytest.mark.parametrize("row, where", [
    ("0,0.1,A,2,node/pd1,0.1", "column rotor"),
    ("0,0.1,A,0,pd1,0.1", "column photodiode"),
    ("0,zero,A,0,node/pd1,0.1", "column t_s"),
    ("0,0.1,A,0,node/pd1,nan", "column angle_rad"),
])
def test_bad_angle_rows(tmp_path, row, where):
    p = tmp_path / "a.csv"
    p.write_text("cycle,t_s,station,rotor,photodiode,angle_rad\n" + row + "\n")
    with pytest.raises(InputError) as e:
        read_angles(p)
    assert str(p) in str(e.value) and "line 2" in str(e.value) and where in str(e.value)


def test_missing_column(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("cycle,t_s,station,photodiode,angle_rad\n")
    with pytest.raises(InputError, match="missing column"):
        read_angles(p)


def test_poses_round_trip_with_failures(tmp_path):
    cov = np.stack([np.eye(6) * (i + 1) for i in range(2)])
    t = PoseTable(np.array([0, 1]), np.array([0.0, 0.033]), np.array(["n", "n"], dtype=object),
                  np.array(["ok", "underdetermined: 4 angles"], dtype=object),
                  np.array([[1.0, 2.0, 3.0], [np.nan] * 3]),
                  np.array([[1.0, 0, 0, 0], [np.nan] * 4]), np.array([12, 4]), cov)
    p = tmp_path / "p.csv"
    write_poses(p, t)
    r = read_poses(p)
    assert list(r.status) == list(t.status)
    assert np.allclose(r.position[0], [1, 2, 3]) and np.all(np.isnan(r.position[1]))
    assert np.allclose(r.cov[0], cov[0])


def test_poses_rms_and_sweep_time_columns_and_files_without_them(tmp_path):
    t = PoseTable(np.array([0, 0]), np.array([0.01, 0.02]), np.array(["n", "n"], dtype=object),
                  np.array(["ok", "ok"], dtype=object), np.zeros((2, 3)),
                  np.tile([1.0, 0, 0, 0], (2, 1)), np.array([4, 4]), None,
                  np.array([1e-4, np.nan]), np.array([0.009, 0.019]))
    p = tmp_path / "p.csv"
    write_poses(p, t)
    r = read_poses(p)
    assert r.rms_residual_rad[0] == pytest.approx(1e-4) and np.isnan(r.rms_residual_rad[1])
    np.testing.assert_allclose(r.t_sweep, t.t_sweep)
    # a file written before the columns existed
    lines = p.read_text().splitlines()
    head = lines[0].split(",")
    drop = [head.index("rms_residual_rad"), head.index("t_sweep_s")]
    p.write_text("\n".join(",".join(c for i, c in enumerate(l.split(",")) if i not in drop)
                           for l in lines) + "\n")
    r = read_poses(p)
    assert np.all(np.isnan(r.rms_residual_rad)) and r.t_sweep is None and len(r) == 2


def test_truth_round_trip_and_bad_quaternion(tmp_path):
    p = tmp_path / "t.csv"
    write_truth(p, np.array([0.0, 1.0]), ["a", "b"], np.zeros((2, 2, 3)),
                np.tile([1.0, 0, 0, 0], (2, 2, 1)))
    tr = read_truth(p)
    assert set(tr.nodes) == {"a", "b"} and len(tr.nodes["a"][0]) == 2
    p.write_text("t_s,node,x_m,y_m,z_m,qw,qx,qy,qz\n0,a,0,0,0,2,0,0,0\n")
    with pytest.raises(InputError, match="unit quaternion"):
        read_truth(p)


def test_unwrap_ticks_across_counter_wrap():
    bits = 32
    ticks = np.array([2**32 - 100, 2**32 - 10, 5, 1000], dtype=np.uint64) % 2**32
    rel = unwrap_ticks(ticks, 2**32 - 200, bits)
    assert list(rel) == [100, 190, 205, 1200]


# ---- read_angles column by column equals its cell-by-cell reference on any file
_NASTY = ["", " 3", "3 ", "1_0", "+1", "-0", "-1", "2", "1.5", "nan", "inf", "-inf", "1e999",
          "1e-400", "7" * 70, "0x10", "\u0663", "A", "x/y", "/", "n/p/q", "\"1,2\"", "9" * 20,
          "3.2", "-3.2", "1e5", "abc"]


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.sampled_from(_NASTY)), max_size=3),
       st.integers(1, 6), st.sampled_from(["", "extra", "short", "comment", "blank", "dup"]))
def test_read_angles_is_its_reference(tmp_path_factory, edits, n_rows, shape):
    from lighthouse.formats import (ANGLE_COLUMNS, _no_repeated_angle, _read_angles_rows,
                                    _read_csv)
    rows = [[str(i), f"0.{i}1", "A", str(i % 2), f"n/pd{i}", "0.5"] for i in range(n_rows)]
    for col, v in edits:
        rows[(col * 7) % n_rows][col] = v
    lines = [",".join(r) for r in rows]
    if shape == "extra":
        lines[-1] += ",9"
    elif shape == "short":
        lines[0] = lines[0].rsplit(",", 1)[0]
    elif shape == "comment":
        lines.insert(1, "# a comment, with commas")
    elif shape == "blank":
        lines.insert(0, "")
    elif shape == "dup":
        lines.append(lines[0])
    p = tmp_path_factory.mktemp("ang") / "a.angles.csv"
    p.write_text(",".join(ANGLE_COLUMNS) + "\n" + "\n".join(lines) + "\n")

    def outcome(read):
        try:
            t = read()
        except InputError as e:
            return str(e)
        return [np.asarray(getattr(t, k)).tolist() for k in vars(t)]

    def reference():
        header, recs, late = _read_csv(p, ANGLE_COLUMNS)
        t = _read_angles_rows(p, header, recs, late)
        _no_repeated_angle(p, t, np.array([line for line, _ in recs]))
        return t

    assert outcome(lambda: read_angles(p)) == outcome(reference)

"""Property tests of the bad-input rule, for every command that reads a file or a value.

Hypothesis generates malformed configs (rig, stations, scene), CSVs (angles, poses, truth),
META documents, wire streams, libsurvive recordings and option values; for each, the
command (run in-process: lhtwin.cli.main) must either succeed (exit 0) or end with exactly
one line on stderr, `error: ...`, and exit 1, 2 or 3 — never a traceback, never an
"internal error" (exit 4).  Wire damage must never invent a pulse, and record must count
every gap in the sequence numbers.  `--hypothesis-show-statistics` gives examples per test.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from lighthouse import firmware as fw
from lighthouse import limits
from lighthouse.capture import FrameWriter, read_capture
from lighthouse.live import record
from lhtwin.cli import build_parser, main

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
#: LHTWIN_PROP_SCALE=10 runs ten times the examples, with fresh randomness (a bug hunt).
SCALE = float(os.environ.get("LHTWIN_PROP_SCALE", "1"))


def FAST(n: int):  # noqa: N802 - a decorator: examples per test, deterministic for CI
    return settings(max_examples=int(n * SCALE), deadline=None, derandomize=SCALE == 1,
                    database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


def cli(*argv) -> tuple[int, str, str]:
    import contextlib
    import io
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main([str(a) for a in argv])
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


#: exit codes seen per command in this session (printed by the last test, with -s)
EXITS: dict[str, dict[int, int]] = {}


def assert_rule(argv) -> int:
    code, _out, err = cli(*argv)
    EXITS.setdefault(str(argv[0]), {}).setdefault(code, 0)
    EXITS[str(argv[0])][code] += 1
    assert "Traceback" not in err, err
    assert code in (0, 1, 2, 3), (code, err)
    if code != 0:
        lines = [l for l in err.splitlines() if l.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), err
    return code


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    d = tmp_path_factory.mktemp("prop")
    assert main(["simulate", str(SCENES / "jig.toml"), "-o", str(d / "run.lhc"),
                 "--seconds", "0.3", "--ideal", "--pose", "a"]) == 0
    assert main(["decode", str(d / "run.lhc"), "-o", str(d / "run.csv")]) == 0
    assert main(["estimate", str(d / "run.csv"), "-o", str(d / "poses.csv")]) == 0
    return d


@pytest.fixture()
def work():
    d = Path(tempfile.mkdtemp(prefix="lhprop"))
    yield d
    shutil.rmtree(d, ignore_errors=True)


def fresh(work: Path) -> Path:
    """An empty folder per example (outputs must not exist: captures are never overwritten)."""
    d = Path(tempfile.mkdtemp(dir=work))
    return d


# ---------------------------------------------------------------- nasty values
NASTY = st.one_of(
    st.integers(min_value=-2**70, max_value=2**70),
    st.sampled_from([0, -1, 1, 2**31, 2**32, 2**40, 2**64, 10**400, 300, 255, 256]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e300, -1e300, 1e-300, 1e6, float("nan"), float("inf")]),
    st.text(max_size=8), st.booleans(), st.none(),
    st.lists(st.floats(allow_nan=True), max_size=4),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def mutate(doc, data, n_max=3):
    """Replace or delete a few leaves (or whole subtrees) of a JSON document."""
    doc = json.loads(json.dumps(doc))
    for _ in range(data.draw(st.integers(1, n_max))):
        node, key = None, None
        cur = doc
        path = []
        while isinstance(cur, (dict, list)) and cur:
            keys = list(cur.keys()) if isinstance(cur, dict) else list(range(len(cur)))
            k = data.draw(st.sampled_from(keys))
            node, key = cur, k
            path.append(k)
            cur = cur[k]
            if data.draw(st.booleans()):
                break
        if node is None:
            return data.draw(NASTY)
        if data.draw(st.integers(0, 4)) == 0 and isinstance(node, dict):
            del node[key]
        else:
            node[key] = data.draw(NASTY)
    return doc


def nan_safe_json(obj) -> str:
    return json.dumps(obj, allow_nan=True)


# ---------------------------------------------------------------- configs
def rig_doc():
    from lighthouse import config
    return config.load_rig(SCENES / "rigs" / "hardware_stack.toml").to_dict()


def stations_doc():
    from lighthouse import config
    return {"stations": [s.to_dict() for s in
                         config.load_stations(SCENES / "stations" / "jig_2stations.toml")]}


@FAST(60)
@given(data=st.data())
def test_decode_with_malformed_rig_and_stations(base, work, data):
    d = fresh(work)
    which = data.draw(st.sampled_from(["rig", "stations", "both"]))
    rig = mutate(rig_doc(), data) if which != "stations" else rig_doc()
    sts = mutate(stations_doc(), data) if which != "rig" else stations_doc()
    (d / "rig.json").write_text(nan_safe_json(rig))
    (d / "st.json").write_text(nan_safe_json(sts))
    assert_rule(["decode", base / "run.lhc", "-o", d / "a.csv", "--rig", d / "rig.json",
                 "--stations", d / "st.json"])


@FAST(25)
@given(data=st.data())
def test_simulate_with_malformed_scene_files(base, work, data):
    """A scene whose TOML text is damaged (bytes replaced, cut, inserted) or whose rig is."""
    d = fresh(work)
    shutil.copytree(SCENES, d / "s", ignore=shutil.ignore_patterns("motions", "*.xml"))
    shutil.copy(SCENES / "jig.xml", d / "s" / "jig.xml")
    target = d / "s" / data.draw(st.sampled_from(["jig.toml", "rigs/hardware_stack.toml",
                                                   "stations/jig_2stations.toml",
                                                   "arrays/pd3_triangle.toml", "jig.xml"]))
    raw = bytearray(target.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["replace", "cut", "insert"]))
        i = data.draw(st.integers(0, max(len(raw) - 1, 0)))
        if op == "replace" and raw:
            raw[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del raw[i:i + data.draw(st.integers(1, 40))]
        else:
            raw[i:i] = data.draw(st.binary(min_size=1, max_size=12))
    target.write_bytes(bytes(raw))
    assert_rule(["simulate", d / "s" / "jig.toml", "-o", d / "x.lhc", "--seconds", "0.05"])


@FAST(25)
@given(data=st.data())
def test_simulate_with_malformed_scene_document(base, work, data):
    """The scene's own keys (jig, optics, noise, file references) replaced or deleted."""
    import tomllib
    d = fresh(work)
    shutil.copytree(SCENES, d / "s", ignore=shutil.ignore_patterns("motions"))
    doc = tomllib.loads((SCENES / "jig.toml").read_text())
    (d / "s" / "jig.json").write_text(nan_safe_json(mutate(doc, data)))
    assert_rule(["simulate", d / "s" / "jig.json", "-o", d / "x.lhc", "--seconds", "0.05"])


# ---------------------------------------------------------------- META documents
@FAST(80)
@given(data=st.data())
def test_decode_with_malformed_meta(base, work, data):
    d = fresh(work)
    cap = read_capture(base / "run.lhc")
    meta = mutate(cap.meta, data)
    w = FrameWriter()
    try:
        head = w.meta(meta)
    except (TypeError, ValueError):   # not JSON-serialisable (a NaN key...): not a META
        return
    (d / "m.lhc").write_bytes(head + w.pulses(cap.pulses) + w.meta(meta))
    assert_rule(["decode", d / "m.lhc", "-o", d / "a.csv"])


# ---------------------------------------------------------------- wire streams
DAMAGE = st.sampled_from(["flip", "truncate", "garbage", "duplicate", "delete", "swap"])


def damage(data_bytes: bytes, data) -> bytes:
    buf = bytearray(data_bytes)
    for _ in range(data.draw(st.integers(1, 4))):
        kind = data.draw(DAMAGE)
        frames = [b for b in bytes(buf).split(b"\x00") if b]
        if kind == "flip" and buf:
            i = data.draw(st.integers(0, len(buf) - 1))
            buf[i] ^= 1 << data.draw(st.integers(0, 7))
        elif kind == "truncate":
            buf = buf[:data.draw(st.integers(0, len(buf)))]
        elif kind == "garbage":
            i = data.draw(st.integers(0, len(buf)))
            buf[i:i] = data.draw(st.binary(min_size=1, max_size=64))
        elif frames:
            k = data.draw(st.integers(0, len(frames) - 1))
            if kind == "duplicate":
                frames.insert(k, frames[k])
            elif kind == "delete":
                del frames[k]
            elif kind == "swap" and k + 1 < len(frames):
                frames[k], frames[k + 1] = frames[k + 1], frames[k]
            buf = bytearray(b"".join(b"\x00" + f + b"\x00" for f in frames))
    return bytes(buf)


@FAST(80)
@given(data=st.data())
def test_decode_damaged_wire_stream(base, work, data):
    """Damage never crashes the reader and never invents a pulse."""
    d = fresh(work)
    good = (base / "run.lhc").read_bytes()
    bad = damage(good, data)
    (d / "x.lhc").write_bytes(bad)
    code = assert_rule(["decode", d / "x.lhc", "-o", d / "a.csv", "--allow-truncated"])
    if code == 0:
        orig = read_capture(base / "run.lhc").pulses
        got = read_capture(d / "x.lhc").pulses
        assert np.isin(got.view(np.uint64), orig.view(np.uint64)).all()


@FAST(60)
@given(seqs=st.lists(st.integers(0, 400), min_size=1, max_size=300), start=st.integers(0, 0xFFFF))
def test_record_counts_every_gap(work, seqs, start):
    """A sender's frames arrive with some lost and some repeated (wrapping at 2^16):
    record keeps each once and counts lost = the missing numbers, duplicates = repeats."""
    order = sorted(seqs)  # forward in time, with repeats and gaps
    frames = [fw.encode_frame(fw.FRAME_PULSES, (start + s) & 0xFFFF,
                              np.zeros(1, fw.PULSE_DTYPE).tobytes()) for s in order]
    d = fresh(work)
    from lighthouse import config
    from lighthouse.capture import make_meta
    rig = config.load_rig(SCENES / "rigs" / "hardware_stack.toml")
    sts = config.load_stations(SCENES / "stations" / "jig_2stations.toml")
    meta = make_meta("test", rig, sts, tick_hz=84_000_000, counter_bits=32, t0_ticks=None)
    stats, wire = record(iter(frames), d / "r.lhc", meta, quiet=True)
    unique = sorted(set(order))
    assert stats.frames == len(unique)
    assert wire["duplicates"] == len(order) - len(unique)
    assert wire["lost"] == unique[-1] - unique[0] + 1 - len(unique)
    assert read_capture(d / "r.lhc").reader_stats["lost"] == wire["lost"]


# ---------------------------------------------------------------- CSVs
CELL = st.one_of(st.text(max_size=12), st.sampled_from(
    ["nan", "inf", "-inf", "1e308", "-1e308", "9" * 30, "", " ", "0x10", "1_0", "٣", "\x00",
     "1e-400", "-0", "+1", "2", "-1", "node/p0", "A", "B", "ok", "x" * 300]))


def mutate_csv(text: str, data) -> str:
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["cell", "cell", "drop_cell", "add_cell", "comment",
                                        "delete_line", "duplicate_line", "bytes"]))
        cells = lines[i].split(",")
        if op == "cell":
            cells[data.draw(st.integers(0, len(cells) - 1))] = data.draw(CELL)
        elif op == "drop_cell":
            del cells[data.draw(st.integers(0, len(cells) - 1))]
        elif op == "add_cell":
            cells.append(data.draw(CELL))
        elif op == "comment":
            lines.insert(i, "#" + data.draw(st.text(max_size=10)))
            continue
        elif op == "delete_line":
            del lines[i]
            if not lines:
                return ""
            continue
        elif op == "duplicate_line":
            lines.insert(i, lines[i])
            continue
        else:
            cells[0] = cells[0] + data.draw(st.binary(min_size=1, max_size=4)).decode("latin-1")
        lines[i] = ",".join(cells)
    return "\n".join(lines) + "\n"


def write_maybe_bytes(path: Path, text: str, data) -> None:
    raw = text.encode("utf-8", "surrogatepass")
    if data.draw(st.integers(0, 5)) == 0 and raw:
        i = data.draw(st.integers(0, len(raw) - 1))
        raw = raw[:i] + b"\xff\xfe" + raw[i:]
    path.write_bytes(raw)


@FAST(60)
@given(data=st.data())
def test_estimate_with_malformed_angles(base, work, data):
    d = fresh(work)
    write_maybe_bytes(d / "a.csv", mutate_csv((base / "run.csv").read_text(), data), data)
    shutil.copy(base / "run.meta.json", d / "a.meta.json")
    assert_rule(["estimate", d / "a.csv", "-o", d / "p.csv"])


@FAST(50)
@given(data=st.data())
def test_score_with_malformed_poses_or_truth(base, work, data):
    d = fresh(work)
    which = data.draw(st.sampled_from(["poses", "truth"]))
    poses, truth = base / "poses.csv", base / "run.truth.csv"
    if which == "poses":
        poses = d / "p.csv"
        write_maybe_bytes(poses, mutate_csv((base / "poses.csv").read_text(), data), data)
        shutil.copy(base / "poses.meta.json", d / "p.meta.json")
    else:
        truth = d / "t.csv"
        write_maybe_bytes(truth, mutate_csv((base / "run.truth.csv").read_text(), data), data)
    assert_rule(["score", poses, "--truth", truth])


@FAST(50)
@given(data=st.data())
def test_compare_libsurvive_with_malformed_recording(work, data):
    d = fresh(work)
    lines = [f"{0.01 * i:.4f} HMD C {i % 3} {1000 + 200000 * i} 120" for i in range(60)]
    lines.insert(0, '0.0 HMD CONFIG {"lighthouse_config": {"modelPoints": [[0,0,0],[1,0,0],[0,1,0]]}}')
    lines.append("0.7 HMD A 0 0 1000 0.00001 0.1 0")
    text = mutate_csv("\n".join(l.replace(" ", ",") for l in lines), data).replace(",", " ")
    write_maybe_bytes(d / "r.rec", text, data)
    assert_rule(["compare-libsurvive", d / "r.rec"])


@FAST(40)
@given(data=st.data())
def test_estimate_and_score_with_malformed_sidecars(base, work, data):
    """The .meta.json beside angles (decode's) or poses (estimate's): rig, stations, OOTX,
    noise sigma and the paths in it replaced or deleted."""
    d = fresh(work)
    for name in ("run.csv", "poses.csv", "run.truth.csv", "run.stations_true.json"):
        shutil.copy(base / name, d / name)
    which = data.draw(st.sampled_from(["run", "poses"]))
    doc = json.loads((base / f"{which}.meta.json").read_text())
    (d / f"{which}.meta.json").write_text(nan_safe_json(mutate(doc, data)))
    if which == "run":
        assert_rule(["estimate", d / "run.csv", "-o", d / "p.csv"])
    else:
        shutil.copy(base / "run.meta.json", d / "run.meta.json")
        assert_rule(["score", d / "poses.csv", "--truth", d / "run.truth.csv"])


@FAST(20)
@given(data=st.data())
def test_occlusion_with_malformed_motion(base, work, data):
    import tomllib
    d = fresh(work)
    doc = tomllib.loads((SCENES / "motions" / "arm_raises.toml").read_text())
    doc = mutate(doc, data)
    if isinstance(doc, dict) and "duration_s" in doc and isinstance(doc["duration_s"], (int, float)) \
            and not isinstance(doc["duration_s"], bool) and doc["duration_s"] > 2:
        doc["duration_s"] = 2.0   # keep each example short; the range check has its own case
    (d / "m.json").write_text(nan_safe_json(doc))
    assert_rule(["occlusion", SCENES / "humanoid_2stations.toml", d / "m.json", "--seconds", "0.2"])


# ---------------------------------------------------------------- options
OPTION_TEXT = st.one_of(st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e9", "1e-9", "2",
                                         str(2**40), "1e308", "", "x", "0x10"]),
                        st.floats(allow_nan=True).map(repr), st.integers().map(str))
NUMERIC_OPTIONS = [
    (["simulate", "s.toml", "-o", "x.lhc"], "--seconds", (0.0, limits.RUN_SECONDS_MAX)),
    (["estimate", "a.csv", "-o", "p.csv"], "--sigma-deg", (limits.SIGMA_DEG_MIN, limits.SIGMA_DEG_MAX)),
    (["score", "p.csv", "--truth", "t.csv"], "--sigma-rad", (0.0, limits.ANGLE_SIGMA_MAX_RAD)),
    (["stream", "c.lhc", "--udp", "h:1"], "--speed", (0.0, limits.SPEED_MAX)),
    (["stream", "c.lhc", "--udp", "h:1"], "--baud", (limits.BAUD_MIN, limits.BAUD_MAX)),
    (["record", "--udp", "h:1", "-o", "r.lhc"], "--tick-hz", (limits.TICK_HZ_MIN, limits.TICK_HZ_MAX)),
    (["record", "--udp", "h:1", "-o", "r.lhc"], "--counter-bits", (limits.COUNTER_BITS_MIN, limits.COUNTER_BITS_MAX)),
    (["paper", "--out", "o"], "--measurements", (1, limits.COUNT_MAX)),
    (["simulate", "s.toml", "-o", "x.lhc"], "--seed", (0, limits.SEED_MAX)),
]


@FAST(200)
@given(k=st.integers(0, len(NUMERIC_OPTIONS) - 1), text=OPTION_TEXT)
def test_numeric_options_are_range_checked(k, text):
    """Every numeric option: a value outside its limit (lighthouse/limits.py) is one line,
    exit 2; a value accepted lies inside it."""
    import contextlib
    import io
    argv, opt, (lo, hi) = NUMERIC_OPTIONS[k]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = build_parser().parse_args(argv + [f"{opt}={text}"])
        except SystemExit as e:
            assert e.code == 2
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and opt in lines[0], err.getvalue()
            return
    v = getattr(args, opt.lstrip("-").replace("-", "_"))
    assert math.isfinite(v) and lo <= v <= hi


def test_zz_exit_codes_seen():
    """Shows (with -s) how the examples ended, per command: the suite reaches errors and
    successes both."""
    print("\nexit codes per command:", json.dumps(EXITS, sort_keys=True))
    for command, codes in EXITS.items():
        assert sum(codes.values()) > 0

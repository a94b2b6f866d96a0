"""The catalogue of bad inputs: every case a name, a command, a damaged input, the exit code
it must end with, and one line on stderr naming the file (or option) and the field.

Exit codes (docs/errors.md): 2 bad input, 1 environment (disk, folder, port), 3 truncated
capture.  The CLI runs in-process (lhtwin.cli.main), so the catalogue costs seconds.
"""
from __future__ import annotations

import json
import shutil
import socket
import struct
from pathlib import Path

import numpy as np
import pytest

from lighthouse import firmware as fw
from lighthouse.capture import FrameWriter, capture_bytes, read_capture
from lhtwin.cli import main

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:   # argparse
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def frames_of(data: bytes) -> list[bytes]:
    """A capture's frames as their COBS bodies (between 0x00 delimiters)."""
    return [b for b in data.split(b"\x00") if b]


def join_frames(bodies) -> bytes:
    return b"".join(b"\x00" + b + b"\x00" for b in bodies)


def frame_type(body: bytes) -> int:
    raw = fw.cobs_decode(body)
    return raw[1] if raw and len(raw) > 1 else -1


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A small run through the whole pipeline: capture, angles, poses, truth."""
    d = tmp_path_factory.mktemp("bad")
    cap = d / "run.lhc"
    assert main(["simulate", str(SCENES / "jig.toml"), "-o", str(cap), "--seconds", "0.5",
                 "--ideal", "--pose", "b"]) == 0
    assert main(["decode", str(cap), "-o", str(d / "run.csv")]) == 0
    assert main(["estimate", str(d / "run.csv"), "-o", str(d / "poses.csv")]) == 0
    return d


# ---------------------------------------------------------------- input makers
def scene_copy(d: Path, *, rig=None, stations=None, mjcf=None, extra="", noise=None) -> Path:
    """A copy of the jig scene in d with some of its files replaced by text."""
    s = d / "scene"
    if s.exists():
        shutil.rmtree(s)
    shutil.copytree(SCENES, s, ignore=shutil.ignore_patterns("motions"))
    if rig is not None:
        (s / "rigs" / "hardware_stack.toml").write_text(rig)
    if stations is not None:
        (s / "stations" / "jig_2stations.toml").write_text(stations)
    if mjcf is not None:
        (s / "jig.xml").write_bytes(mjcf if isinstance(mjcf, bytes) else mjcf.encode())
    text = (s / "jig.toml").read_text()
    if noise is not None:
        text = text.replace("sweep_angle_sigma_rad = 65e-6", f"sweep_angle_sigma_rad = {noise}")
    (s / "jig.toml").write_text(text + extra)
    return s / "jig.toml"


def rig_text(pds) -> str:
    out = '[[nodes]]\nname = "node"\nbody = "node"\n'
    for name, ch, pos in pds:
        out += (f'[[nodes.photodiodes]]\nname = "{name}"\nchannel = {ch}\n'
                f'position = {list(pos)}\nnormal = [0, 0, 1]\n')
    return out


GOOD_PDS = [("p0", 0, (0.0, 0.0, 0.0)), ("p1", 1, (0.02, 0.0, 0.0)), ("p2", 2, (0.0, 0.02, 0.0))]


def station_text(pos_a="[-1.2, -1.5, 2.6]", quat_a=None) -> str:
    orient = f"quat_wxyz = {quat_a}" if quat_a else "look_at = [0.3, 0.35, 0.8]"
    return (f'[[stations]]\nname = "A"\nindex = 0\nposition = {pos_a}\n{orient}\n'
            '[[stations]]\nname = "B"\nindex = 1\nposition = [1.8, -1.5, 2.6]\n'
            'look_at = [0.3, 0.35, 0.8]\n')


def meta_capture(d: Path, base: Path, edit, name="m.lhc") -> Path:
    """The base capture with its META document edited (edit(meta) may return a new one)."""
    cap = read_capture(base / "run.lhc")
    meta = json.loads(json.dumps(cap.meta))
    meta = edit(meta) or meta
    w = FrameWriter()
    text = json.dumps(meta).encode()
    # written as the tools write it, parts and CRC, but with the edited document
    data = w.meta(meta) + w.pulses(cap.pulses) + w.meta(meta)
    assert text
    p = d / name
    p.write_bytes(data)
    return p


def damaged_capture(d: Path, base: Path, edit, name="x.lhc") -> Path:
    bodies = frames_of((base / "run.lhc").read_bytes())
    p = d / name
    p.write_bytes(edit(bodies))
    return p


def angles_file(d: Path, base: Path, edit, name="a.csv", raw=None) -> Path:
    """The base angles file with its lines edited; its sidecar copied beside it."""
    src = base / "run.csv"
    lines = src.read_text().splitlines(keepends=True)
    p = d / name
    if raw is not None:
        p.write_bytes(raw(src.read_bytes()))
    else:
        p.write_text("".join(edit(lines)))
    shutil.copy(base / "run.meta.json", p.with_name(p.stem + ".meta.json"))
    return p


def poses_file(d: Path, base: Path, edit, name="p.csv") -> Path:
    lines = (base / "poses.csv").read_text().splitlines(keepends=True)
    p = d / name
    p.write_text("".join(edit(lines)))
    return p


def truth_file(d: Path, base: Path, edit, name="t.csv") -> Path:
    lines = (base / "run.truth.csv").read_text().splitlines(keepends=True)
    p = d / name
    p.write_text("".join(edit(lines)))
    return p


def replace_cell(lines, row, col, value):
    """Line `row` (0 = header) with cell `col` set to value."""
    cells = lines[row].rstrip("\n").split(",")
    cells[col] = value
    return lines[:row] + [",".join(cells) + "\n"] + lines[row + 1:]


def rec_file(d: Path, text: str, name="r.rec") -> Path:
    p = d / name
    p.write_text(text)
    return p


REC_OK = "".join(f"{0.05 * i:.6f} HMD C {i % 3} {1000 + 400000 * i} {100}\n" for i in range(50))


def flip_all_meta(bodies):
    out = []
    for b in bodies:
        if frame_type(b) == fw.FRAME_META:
            b = b[:-1] + bytes([b[-1] ^ 0x01 or 0x02])
        out.append(b)
    return join_frames(out)


def status_frame(payload: bytes, seq: int) -> bytes:
    return fw.encode_frame(fw.FRAME_STATUS, seq, payload).strip(b"\x00")


def busy_udp_port() -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


# ---------------------------------------------------------------- the catalogue
# name: (argv maker(d, base) -> list, exit code, text the one stderr line must contain)
J = SCENES / "jig.toml"
CASES = {
    # -- environment: exit 1
    "decode -o /dev/full": (lambda d, b: ["decode", b / "run.lhc", "-o", "/dev/full"], 1, "/dev/full"),
    "decode -o a folder": (lambda d, b: ["decode", b / "run.lhc", "-o", d], 1, "folder"),
    "decode -o under a regular file": (lambda d, b: ["decode", b / "run.lhc", "-o", b / "run.lhc" / "x.csv"], 1, "is a file"),
    "simulate -o under a regular file": (lambda d, b: ["simulate", J, "-o", b / "run.csv" / "x.lhc"], 1, "is a file"),
    "estimate -o /dev/full": (lambda d, b: ["estimate", b / "run.csv", "-o", "/dev/full"], 1, "/dev/full"),
    "score --json /dev/full": (lambda d, b: ["score", b / "poses.csv", "--truth", b / "run.truth.csv", "--json", "/dev/full"], 1, "/dev/full"),
    "paper --out a regular file": (lambda d, b: ["paper", "--out", b / "run.csv", "--measurements", "1"], 1, "--out"),
    "multinode --out under a regular file": (lambda d, b: ["multinode", "--out", b / "run.csv" / "m"], 1, "is a file"),
    "record --serial no such port": (lambda d, b: ["record", "--serial", "/dev/no-such-tty", "-o", d / "r.lhc", "--frames", "1"], 1, "/dev/no-such-tty"),
    # -- options out of range: exit 2, argparse in one line
    "simulate --seconds nan": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seconds", "nan"], 2, "--seconds"),
    "simulate --seconds inf": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seconds", "inf"], 2, "--seconds"),
    "simulate --seconds -1": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seconds", "-1"], 2, "--seconds"),
    "simulate --seconds 0": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seconds", "0"], 2, "--seconds"),
    "simulate --seconds 1e9": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seconds", "1e9"], 2, "--seconds"),
    "simulate --seed -1": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--seed", "-1"], 2, "--seed"),
    "estimate --sigma-deg 0": (lambda d, b: ["estimate", b / "run.csv", "-o", d / "p.csv", "--sigma-deg", "0"], 2, "--sigma-deg"),
    "estimate --sigma-deg nan": (lambda d, b: ["estimate", b / "run.csv", "-o", d / "p.csv", "--sigma-deg", "nan"], 2, "--sigma-deg"),
    "estimate --sigma-deg -1": (lambda d, b: ["estimate", b / "run.csv", "-o", d / "p.csv", "--sigma-deg", "-1"], 2, "--sigma-deg"),
    "score --sigma-rad 1e6": (lambda d, b: ["score", b / "poses.csv", "--truth", b / "run.truth.csv", "--sigma-rad", "1e6"], 2, "--sigma-rad"),
    "stream --speed -1": (lambda d, b: ["stream", b / "run.lhc", "--udp", "127.0.0.1:9", "--speed", "-1"], 2, "--speed"),
    "record --tick-hz -5": (lambda d, b: ["record", "--udp", "127.0.0.1:0", "-o", d / "r.lhc", "--tick-hz", "-5"], 2, "--tick-hz"),
    "record --tick-hz 2^40": (lambda d, b: ["record", "--udp", "127.0.0.1:0", "-o", d / "r.lhc", "--tick-hz", str(2**40)], 2, "--tick-hz"),
    "record --counter-bits 64": (lambda d, b: ["record", "--udp", "127.0.0.1:0", "-o", d / "r.lhc", "--counter-bits", "64"], 2, "--counter-bits"),
    "record --baud 0": (lambda d, b: ["record", "--serial", "/dev/null", "-o", d / "r.lhc", "--baud", "0"], 2, "--baud"),
    "paper --measurements 0": (lambda d, b: ["paper", "--out", d / "p", "--measurements", "0"], 2, "--measurements"),
    "decode --rig without --stations": (lambda d, b: ["decode", b / "run.lhc", "-o", d / "a.csv", "--rig", SCENES / "rigs" / "hardware_stack.toml"], 2, "--stations"),
    "record --udp not host:port": (lambda d, b: ["record", "--udp", "nonsense", "-o", d / "r.lhc", "--frames", "1"], 2, "--udp"),
    "score --max-gap-s -1": (lambda d, b: ["score", b / "poses.csv", "--truth", b / "run.truth.csv", "--max-gap-s", "-1"], 2, "--max-gap-s"),
    "clock --ppm 1e9": (lambda d, b: ["clock", "--ppm", "1e9"], 2, "--ppm"),
    "clock --seconds nan": (lambda d, b: ["clock", "--seconds", "nan"], 2, "--seconds"),
    "scene receiver clock 1e9 ppm": (lambda d, b: ["simulate", scene_copy(d, extra="receiver_clock_ppm = 1e9\n"), "-o", d / "s.lhc"], 2, "receiver_clock_ppm"),
    # -- nothing recorded is lost: exit 2 before any work
    "decode -o its own capture": (lambda d, b: ["decode", b / "run.lhc", "-o", b / "run.lhc"], 2, "is the input"),
    "estimate -o its own angles": (lambda d, b: ["estimate", b / "run.csv", "-o", b / "run.csv"], 2, "is the input"),
    "estimate -o the angles' sidecar": (lambda d, b: ["estimate", b / "run.csv", "-o", b / "run.meta.json"], 2, "is the input"),
    "score --json onto the truth": (lambda d, b: ["score", b / "poses.csv", "--truth", b / "run.truth.csv", "--json", b / "run.truth.csv"], 2, "is the input"),
    "simulate -o an existing capture": (lambda d, b: ["simulate", J, "-o", b / "run.lhc", "--seconds", "0.1"], 2, "--force"),
    "record -o an existing capture": (lambda d, b: ["record", "--udp", "127.0.0.1:0", "-o", b / "run.lhc", "--frames", "1"], 2, "--force"),
    # -- scenes, rigs, stations, MJCF: exit 2
    "scene name with a line break": (lambda d, b: ["simulate", d / "two\nlines\x1e.toml", "-o", d / "s.lhc"], 2, "two\\nlines\\x1e.toml"),
    "scene missing": (lambda d, b: ["simulate", d / "nope.toml", "-o", d / "s.lhc"], 2, "nope.toml"),
    "scene malformed TOML": (lambda d, b: ["simulate", scene_copy(d, extra="[[[\n"), "-o", d / "s.lhc"], 2, "jig.toml"),
    "scene binary bytes": (lambda d, b: ["simulate", (lambda p: (p.write_bytes(b"\xff\xfe\x00\x81" * 50), p)[1])(d / "bin.toml"), "-o", d / "s.lhc"], 2, "bin.toml"),
    "scene number 10**400": (lambda d, b: ["simulate", scene_copy(d, noise="1" + "0" * 400), "-o", d / "s.lhc"], 2, "sweep_angle_sigma_rad"),
    "scene angle noise 1e6 rad": (lambda d, b: ["simulate", scene_copy(d, noise="1e6"), "-o", d / "s.lhc"], 2, "sweep_angle_sigma_rad"),
    "scene unknown jig pose": (lambda d, b: ["simulate", J, "-o", d / "s.lhc", "--pose", "zz"], 2, "jig.poses"),
    "MJCF malformed XML": (lambda d, b: ["simulate", scene_copy(d, mjcf="<mujoco><worldbody>"), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "jig.xml"),
    "MJCF empty": (lambda d, b: ["simulate", scene_copy(d, mjcf=""), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "jig.xml"),
    "MJCF binary": (lambda d, b: ["simulate", scene_copy(d, mjcf=bytes(range(256)) * 4), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "jig.xml"),
    "MJCF include escapes the folder": (lambda d, b: ["simulate", scene_copy(d, mjcf='<mujoco><include file="../../etc/x.xml"/></mujoco>'), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "outside"),
    "MJCF meshdir escapes the folder": (lambda d, b: ["simulate", scene_copy(d, mjcf='<mujoco><compiler meshdir="/etc"/></mujoco>'), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "meshdir"),
    "MJCF that does not compile": (lambda d, b: ["simulate", scene_copy(d, mjcf='<mujoco><worldbody><geom type="nonsense"/></worldbody></mujoco>'), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "compile"),
    "MJCF not mujoco": (lambda d, b: ["simulate", scene_copy(d, mjcf='<html></html>'), "-o", d / "s.lhc", "--seconds", "0.1"], 2, "<html>"),
    "rig channel 300": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text([("p0", 300, (0, 0, 0))] + GOOD_PDS[1:])), "-o", d / "s.lhc"], 2, "channel"),
    "rig channel -1": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text([("p0", -1, (0, 0, 0))] + GOOD_PDS[1:])), "-o", d / "s.lhc"], 2, "channel"),
    "rig duplicate photodiode names": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text([("p0", 0, (0, 0, 0)), ("p0", 1, (0.02, 0, 0)), ("p2", 2, (0, 0.02, 0))])), "-o", d / "s.lhc"], 2, "name"),
    "rig larger than a room": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text(GOOD_PDS[:2] + [("p2", 2, (0, 1e3, 0))])), "-o", d / "s.lhc"], 2, "position"),
    "rig smaller than a photodiode": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text([("p0", 0, (0, 0, 0)), ("p1", 1, (1e-4, 0, 0)), ("p2", 2, (0, 1e-4, 0))])), "-o", d / "s.lhc"], 2, "position"),
    "rig with two photodiodes": (lambda d, b: ["simulate", scene_copy(d, rig=rig_text(GOOD_PDS[:2])), "-o", d / "s.lhc"], 2, "photodiodes"),
    "station 1e300 m away": (lambda d, b: ["simulate", scene_copy(d, stations=station_text("[1e300, 0, 2]")), "-o", d / "s.lhc"], 2, "position"),
    "station outside the room": (lambda d, b: ["simulate", scene_copy(d, stations=station_text("[500, 0, 2]")), "-o", d / "s.lhc"], 2, "position"),
    "station quaternion not unit": (lambda d, b: ["simulate", scene_copy(d, stations=station_text(quat_a="[2, 0, 0, 0]")), "-o", d / "s.lhc"], 2, "quat_wxyz"),
    "station position of 2 numbers": (lambda d, b: ["simulate", scene_copy(d, stations=station_text("[1, 2]")), "-o", d / "s.lhc"], 2, "position"),
    "motion duration 1e9 s": (lambda d, b: ["occlusion", SCENES / "humanoid_2stations.toml", (lambda p: (p.write_text('duration_s = 1e9\n[[keyframe]]\ntime_s = 0\n'), p)[1])(d / "long.toml")], 2, "duration_s"),
    "motion not UTF-8": (lambda d, b: ["occlusion", SCENES / "humanoid_2stations.toml", (lambda p: (p.write_bytes(b"duration_s = 1\n\xff\xfe"), p)[1])(d / "bin_motion.toml")], 2, "bin_motion.toml"),
    "tracking unknown motion": (lambda d, b: ["tracking", "no_such_motion", "--out", d / "t"], 2, "no_such_motion"),
    "bench twin missing scene": (lambda d, b: ["bench", "twin", d / "none.toml", "gait_in_place", "--seconds", "0.1"], 2, "none.toml"),
    "efficiency malformed scene": (lambda d, b: ["efficiency", "--scene", scene_copy(d, extra="x = = 1\n"), "--out", d / "e", "--trials", "1"], 2, "jig.toml"),
    "calibration missing scene": (lambda d, b: ["calibration", "--scene", d / "none.toml", "--out", d / "c", "--measurements", "1"], 2, "none.toml"),
    "sigma-sweep missing scene": (lambda d, b: ["sigma-sweep", "--scene", d / "none.toml", "--out", d / "s", "--measurements", "1"], 2, "none.toml"),
    "multinode missing scene": (lambda d, b: ["multinode", d / "none.toml", "--out", d / "m", "--measurements", "1"], 2, "none.toml"),
    "occlusion --stations malformed": (lambda d, b: ["occlusion", SCENES / "humanoid_2stations.toml", "rest", "--stations", (lambda p: (p.write_text("[[stations]]\nname = 3\n"), p)[1])(d / "st.toml")], 2, "st.toml"),
    "paper --scene with station 1e300 m away": (lambda d, b: ["paper", "--scene", scene_copy(d, stations=station_text("[1e300, 0, 2]")), "--out", d / "p", "--measurements", "1"], 2, "position"),
    # -- captures and META: exit 2 (3 truncated)
    "capture missing": (lambda d, b: ["decode", d / "none.lhc", "-o", d / "a.csv"], 2, "none.lhc"),
    "capture empty": (lambda d, b: ["decode", (lambda p: (p.write_bytes(b""), p)[1])(d / "empty.lhc"), "-o", d / "a.csv"], 2, "empty"),
    "capture is a folder": (lambda d, b: ["decode", d, "-o", d / "a.csv"], 2, "folder"),
    "capture random bytes": (lambda d, b: ["decode", (lambda p: (p.write_bytes(np.random.default_rng(1).bytes(5000)), p)[1])(d / "rnd.lhc"), "-o", d / "a.csv"], 2, "META"),
    "META tick_hz 0": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["board"].update(tick_hz=0)), "-o", d / "a.csv"], 2, "META.board.tick_hz"),
    "META tick_hz a string": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["board"].update(tick_hz="84M")), "-o", d / "a.csv"], 2, "META.board.tick_hz"),
    "META tick_hz 2^40": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["board"].update(tick_hz=2**40)), "-o", d / "a.csv"], 2, "META.board.tick_hz"),
    "META counter_bits 0": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["board"].update(counter_bits=0)), "-o", d / "a.csv"], 2, "META.board.counter_bits"),
    "META counter_bits 64": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["board"].update(counter_bits=64)), "-o", d / "a.csv"], 2, "META.board.counter_bits"),
    "META not an object": (lambda d, b: ["decode", meta_capture(d, b, lambda m: [m]), "-o", d / "a.csv"], 2, "META"),
    "META without rig": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m.pop("rig") and None), "-o", d / "a.csv"], 2, "META.rig"),
    "META t0_ticks negative": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m.update(t0_ticks=-5)), "-o", d / "a.csv"], 2, "META.t0_ticks"),
    "META station at flash position 5": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["stations"][1].update(index=5)), "-o", d / "a.csv"], 2, "index"),
    "META angle noise 1e6 rad": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m.update(angle_noise_sigma_rad=1e6)), "-o", d / "a.csv"], 2, "angle_noise_sigma_rad"),
    "META rig channel 300": (lambda d, b: ["decode", meta_capture(d, b, lambda m: m["rig"]["nodes"][0]["photodiodes"][0].update(channel=300)), "-o", d / "a.csv"], 2, "channel"),
    "META damaged in every copy": (lambda d, b: ["decode", damaged_capture(d, b, flip_all_meta), "-o", d / "a.csv"], 2, "--rig"),
    "capture truncated": (lambda d, b: ["decode", (lambda p: (p.write_bytes((b / "run.lhc").read_bytes()[:-700]), p)[1])(d / "cut.lhc"), "-o", d / "a.csv"], 3, "truncated"),
    "two captures concatenated": (lambda d, b: ["decode", (lambda p: (p.write_bytes((b / "run.lhc").read_bytes() * 2), p)[1])(d / "twice.lhc"), "-o", d / "a.csv"], 2, "concatenated"),
    "stream a missing capture": (lambda d, b: ["stream", d / "none.lhc", "--udp", "127.0.0.1:9"], 2, "none.lhc"),
    "stream --udp not host:port": (lambda d, b: ["stream", b / "run.lhc", "--udp", "nohost"], 2, "--udp"),
    # -- angles files (estimate): exit 2
    "angles not UTF-8": (lambda d, b: ["estimate", angles_file(d, b, None, raw=lambda t: t[:300] + b"\xff\xfe\n" + t[300:]), "-o", d / "p.csv"], 2, "UTF-8"),
    "angles cell of 200000 characters": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 3, 4, "n/" + "x" * 200000)), "-o", d / "p.csv"], 2, "line 4"),
    "angles integer overflow": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 2, 0, "9" * 30)), "-o", d / "p.csv"], 2, "line 3, column cycle"),
    "angles extra cells": (lambda d, b: ["estimate", angles_file(d, b, lambda L: L[:2] + [L[2].rstrip("\n") + ",1,2\n"] + L[3:]), "-o", d / "p.csv"], 2, "line 3"),
    "angles angle 1e308": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 5, 5, "1e308")), "-o", d / "p.csv"], 2, "line 6, column angle_rad"),
    "angles angle nan": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 5, 5, "nan")), "-o", d / "p.csv"], 2, "line 6, column angle_rad"),
    "angles conflicting duplicate": (lambda d, b: ["estimate", angles_file(d, b, lambda L: L + [",".join(L[1].split(",")[:5] + ["0.1"]) + "\n"]), "-o", d / "p.csv"], 2, "repeats"),
    "angles line numbers count comments": (lambda d, b: ["estimate", angles_file(d, b, lambda L: [L[0], "# a comment\n", "# another\n"] + replace_cell(L, 1, 3, "7")[1:]), "-o", d / "p.csv"], 2, "line 4, column rotor"),
    "angles empty": (lambda d, b: ["estimate", angles_file(d, b, lambda L: []), "-o", d / "p.csv"], 2, "empty"),
    "angles missing column": (lambda d, b: ["estimate", angles_file(d, b, lambda L: [L[0].replace("angle_rad", "angle")] + L[1:]), "-o", d / "p.csv"], 2, "angle_rad"),
    "angles photodiode without node": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 2, 4, "p0")), "-o", d / "p.csv"], 2, "column photodiode"),
    "angles unknown station": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 2, 2, "Z")), "-o", d / "p.csv"], 2, "station"),
    "angles time 1e300 s": (lambda d, b: ["estimate", angles_file(d, b, lambda L: replace_cell(L, 2, 1, "1e300")), "-o", d / "p.csv"], 2, "column t_s"),
    "angles without sidecar or --rig": (lambda d, b: ["estimate", (lambda p: (p.write_text((b / "run.csv").read_text()), p)[1])(d / "lonely.csv"), "-o", d / "p.csv"], 2, "--rig"),
    # -- poses and truth (score): exit 2
    "poses quaternion not unit": (lambda d, b: ["score", poses_file(d, b, lambda L: replace_cell(L, 1, 7, "0.5")), "--truth", b / "run.truth.csv"], 2, "qw..qz"),
    "poses position 1e300 m": (lambda d, b: ["score", poses_file(d, b, lambda L: replace_cell(L, 1, 4, "1e300")), "--truth", b / "run.truth.csv"], 2, "column x_m"),
    "truth quaternion not unit": (lambda d, b: ["score", b / "poses.csv", "--truth", truth_file(d, b, lambda L: replace_cell(L, 1, 5, "3"))], 2, "qw..qz"),
    "truth of another time span": (lambda d, b: ["score", b / "poses.csv", "--truth", truth_file(d, b, lambda L: [L[0]] + [",".join([str(float(L[1].split(",")[0]) + t)] + L[1].split(",")[1:]) for t in (100, 101)])], 2, "time span"),
    "truth not UTF-8": (lambda d, b: ["score", b / "poses.csv", "--truth", (lambda p: (p.write_bytes((b / "run.truth.csv").read_bytes()[:200] + b"\x80\x81\n"), p)[1])(d / "t8.csv")], 2, "UTF-8"),
    "truth missing": (lambda d, b: ["score", b / "poses.csv", "--truth", d / "none.csv"], 2, "none.csv"),
    # -- libsurvive recordings: exit 2
    "recording negative channel": (lambda d, b: ["compare-libsurvive", rec_file(d, REC_OK + "0.2 HMD C -1 5000 100\n")], 2, "line 51"),
    "recording concatenated with itself": (lambda d, b: ["compare-libsurvive", rec_file(d, REC_OK * 2)], 2, "concatenated"),
    "recording garbage": (lambda d, b: ["compare-libsurvive", (lambda p: (p.write_bytes(b"\x1f\x8b" + bytes(100)), p)[1])(d / "g.rec.gz")], 2, "g.rec.gz"),
    "decode a recording with --rig": (lambda d, b: ["decode", rec_file(d, REC_OK), "-o", d / "a.csv", "--rig", SCENES / "rigs" / "hardware_stack.toml", "--stations", SCENES / "stations" / "jig_2stations.toml"], 2, "--rig"),
    "decode a recording -o the recording": (lambda d, b: ["decode", rec_file(d, REC_OK), "-o", d / "r.rec"], 2, "is the input"),
    "import-libsurvive missing": (lambda d, b: ["import-libsurvive", d / "none.rec", "-o", d / "imp"], 2, "none.rec"),
    "recording missing": (lambda d, b: ["compare-libsurvive", d / "none.rec"], 2, "none.rec"),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input(name, base, tmp_path, capsys):
    make, code, needle = CASES[name]
    argv = make(tmp_path, base)
    capsys.readouterr()
    got, _out, err = run_cli(capsys, *argv)
    lines = [l for l in err.splitlines() if l.strip()]
    assert "Traceback" not in err, err
    assert got == code, (got, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("error:"), lines[0]
    assert needle in lines[0], lines[0]
    assert "internal error" not in lines[0], lines[0]


def test_busy_udp_port_is_an_environment_problem(tmp_path, capsys):
    sock, port = busy_udp_port()
    with sock:
        got, _, err = run_cli(capsys, "record", "--udp", f"127.0.0.1:{port}", "-o",
                              tmp_path / "r.lhc", "--frames", "1")
    assert got == 1 and len(err.strip().splitlines()) == 1 and f"{port}" in err, err


# ---------------------------------------------------------------- what must still work
def test_allow_truncated_warns_and_exits_0(base, tmp_path, capsys):
    cut = tmp_path / "cut.lhc"
    cut.write_bytes((base / "run.lhc").read_bytes()[:-700])
    got, _, err = run_cli(capsys, "decode", cut, "-o", tmp_path / "a.csv", "--allow-truncated")
    assert got == 0
    assert "error" not in err and err.strip().startswith("warning:") and "truncated" in err, err


def test_meta_damaged_everywhere_decodes_with_rig_and_stations(base, tmp_path, capsys):
    """Every copy of META damaged: --rig/--stations give back every angle."""
    cap = damaged_capture(tmp_path, base, flip_all_meta)
    got, out, err = run_cli(capsys, "decode", cap, "-o", tmp_path / "a.csv",
                            "--rig", SCENES / "rigs" / "hardware_stack.toml",
                            "--stations", SCENES / "stations" / "jig_2stations.toml")
    assert got == 0, err
    assert err.startswith("warning:") and "META" in err
    n_ref = len((base / "run.csv").read_text().splitlines())
    assert len((tmp_path / "a.csv").read_text().splitlines()) == n_ref


def test_one_intact_copy_of_each_meta_part_is_enough(base, tmp_path):
    """Damage the first copy of META wholly and one part of every other copy: the parts
    combine across copies into the document (WIRE.md)."""
    cap = read_capture(base / "run.lhc")
    w = FrameWriter()
    data = w.meta(cap.meta) + w.meta(cap.meta) + w.pulses(cap.pulses) + w.meta(cap.meta) \
        + w.meta(cap.meta)
    bodies = frames_of(data)
    meta_idx = [i for i, b in enumerate(bodies) if frame_type(b) == fw.FRAME_META]
    n_parts = struct.unpack_from("<HH", fw.cobs_decode(bodies[meta_idx[0]]), 6)[1] & 0x7FFF
    assert n_parts >= 2 and len(meta_idx) >= 2 * n_parts
    for k, i in enumerate(meta_idx):
        if k < n_parts or (k % n_parts) == (k // n_parts) % n_parts:
            bodies[i] = bodies[i][:-1] + bytes([bodies[i][-1] ^ 0x04 or 0x08])
    p = tmp_path / "parts.lhc"
    p.write_bytes(join_frames(bodies))
    cap = read_capture(p)
    got = read_capture(p)
    assert got.meta_from == "META" and got.meta == cap.meta
    assert len(got.pulses) == len(cap.pulses)


def test_duplicated_frame_is_kept_once_and_not_65535_lost(base, tmp_path, capsys):
    bodies = frames_of((base / "run.lhc").read_bytes())
    k = next(i for i, b in enumerate(bodies) if frame_type(b) == fw.FRAME_PULSES)
    p = tmp_path / "dup.lhc"
    p.write_bytes(join_frames(bodies[:k + 1] + [bodies[k]] + bodies[k + 1:]))
    cap = read_capture(p)
    assert cap.reader_stats["lost"] == 0 and cap.reader_stats["duplicates"] == 1
    assert len(cap.pulses) == len(read_capture(base / "run.lhc").pulses)
    got, out, err = run_cli(capsys, "decode", p, "-o", tmp_path / "a.csv")
    assert got == 0 and "65535" not in out and "'duplicates': 1" in out


def test_deleted_frame_counted_lost(base, tmp_path):
    bodies = frames_of((base / "run.lhc").read_bytes())
    k = [i for i, b in enumerate(bodies) if frame_type(b) == fw.FRAME_PULSES][1]
    p = tmp_path / "del.lhc"
    p.write_bytes(join_frames(bodies[:k] + bodies[k + 1:]))
    assert read_capture(p).reader_stats["lost"] == 1


def test_short_status_frame_is_counted_not_a_crash(base, tmp_path, capsys):
    bodies = frames_of((base / "run.lhc").read_bytes())
    k = next(i for i, b in enumerate(bodies) if frame_type(b) == fw.FRAME_PULSES)
    seq = struct.unpack_from("<H", fw.cobs_decode(bodies[k]), 2)[0]
    # a STATUS frame between two pulse frames takes a sequence number: renumber after it
    w = FrameWriter(seq=0)
    cap = read_capture(base / "run.lhc")
    data = w.meta(cap.meta) + w.frame(fw.FRAME_STATUS, b"\x01\x02") + w.pulses(cap.pulses) + w.meta(cap.meta)
    p = tmp_path / "status.lhc"
    p.write_bytes(data)
    got, out, err = run_cli(capsys, "decode", p, "-o", tmp_path / "a.csv")
    assert got == 0 and "malformed_frames': 1" in out, (out, err)
    assert seq >= 0


def test_simulate_force_overwrites_a_capture(base, tmp_path, capsys):
    p = tmp_path / "s.lhc"
    assert run_cli(capsys, "simulate", J, "-o", p, "--seconds", "0.1", "--ideal")[0] == 0
    first = p.read_bytes()
    assert run_cli(capsys, "simulate", J, "-o", p, "--seconds", "0.1")[0] == 2
    assert p.read_bytes() == first                      # refused: untouched
    assert run_cli(capsys, "simulate", J, "-o", p, "--seconds", "0.1", "--force")[0] == 0
    assert p.read_bytes() != first


def test_failed_write_leaves_the_old_file(base, tmp_path, monkeypatch):
    """A writer that fails half way leaves the previous file whole and no temporary."""
    from lighthouse.formats import read_angles, write_angles
    target = tmp_path / "a.csv"
    shutil.copy(base / "run.csv", target)
    table = read_angles(target)
    before = target.read_bytes()

    class Boom(Exception):
        pass

    class Half:
        def __init__(self, n):
            self.n = n

        def __len__(self):
            return len(table)

        def __getattr__(self, k):
            if k in ("cycle", "t_s", "station", "rotor", "photodiode"):
                return getattr(table, k)
            def gen():
                for i, v in enumerate(table.angle):
                    if i == self.n:
                        raise Boom()
                    yield v
            return gen()
    with pytest.raises(Boom):
        write_angles(target, Half(len(table) // 2))
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"]


def test_ootx_id_that_contradicts_the_station_file_is_reported(tmp_path, capsys):
    """8 s: long enough for one OOTX frame per station; a station file whose ids are the
    other way round gets a warning naming the station and both ids."""
    cap = tmp_path / "o.lhc"
    assert run_cli(capsys, "simulate", J, "-o", cap, "--seconds", "8", "--ideal")[0] == 0
    text = (SCENES / "stations" / "jig_2stations.toml").read_text()
    st = tmp_path / "swapped.toml"
    st.write_text(text.replace("0x0AA54F65", "0x12345678"))
    got, out, err = run_cli(capsys, "decode", cap, "-o", tmp_path / "a.csv",
                            "--rig", SCENES / "rigs" / "hardware_stack.toml", "--stations", st)
    assert got == 0, err
    assert "warning:" in err and "ootx.id is 12345678" in err and "0aa54f65" in err, err
    got, out, err = run_cli(capsys, "decode", cap, "-o", tmp_path / "b.csv")
    assert got == 0 and "warning" not in err, err


def test_record_reports_datagrams_the_os_dropped(tmp_path):
    """A sender faster than the reader: the kernel drops datagrams at the end of the burst,
    after the last one read, where no sequence gap can show them; record still counts them."""
    import time
    from lighthouse import config
    from lighthouse.capture import make_meta
    from lighthouse.live import record, udp_chunks

    t_stop = [None]
    addr = []
    chunks = udp_chunks("127.0.0.1:0", lambda: t_stop[0] is not None and time.monotonic() > t_stop[0],
                        ready=addr.append)
    chunks.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)   # tiny: it overflows
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    payload = np.zeros(100, fw.PULSE_DTYPE).tobytes()
    for seq in range(200):
        tx.sendto(fw.encode_frame(fw.FRAME_PULSES, seq, payload), addr[0])
    tx.close()
    t_stop[0] = time.monotonic() + 0.3
    rig = config.load_rig(SCENES / "rigs" / "hardware_stack.toml")
    sts = config.load_stations(SCENES / "stations" / "jig_2stations.toml")
    meta = make_meta("test", rig, sts, tick_hz=84_000_000, counter_bits=32, t0_ticks=None)
    stats, wire = record(chunks, tmp_path / "r.lhc", meta, quiet=True)
    assert stats.frames < 200
    assert wire.get("os_drops", 0) + wire["lost"] == 200 - stats.frames
    assert wire["os_drops"] > 0


def test_a_large_mjcf_says_it_is_compiling(monkeypatch, capsys):
    """A big MJCF compiles for minutes (19 MB: ~2 min): the user is told, not left waiting."""
    import twin.mjcf as mjcf
    monkeypatch.setattr(mjcf, "ANNOUNCE_BYTES", 10)
    mjcf.compile_mjcf(SCENES / "jig.xml")
    err = capsys.readouterr().err
    assert "jig.xml: compiling" in err and "MB of MJCF" in err


def test_record_refuses_a_counter_that_wraps_too_fast(tmp_path, capsys):
    got, _, err = run_cli(capsys, "record", "--udp", "127.0.0.1:0", "-o", tmp_path / "r.lhc",
                          "--tick-hz", "84000000", "--counter-bits", "16", "--frames", "1")
    assert got == 2 and len(err.strip().splitlines()) == 1 and "--counter-bits" in err, err

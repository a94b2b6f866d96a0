"""Live ingest: the twin streams a capture's bytes as a board would, into a pseudo-terminal
(read back with pyserial) and over loopback UDP; `record` keeps every intact frame, stops
cleanly on Ctrl-C, and a recording killed mid-write keeps every complete frame."""
import os
import signal
import socket
import subprocess
import sys
import threading
import tty
import time
from pathlib import Path

import numpy as np
import pytest

from lighthouse import config
from lighthouse import firmware as fw
from lighthouse.capture import make_meta, read_capture, write_capture
from lighthouse.live import capture_frames, record, serial_chunks, stream, udp_chunks

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    import twin

    scene = config.load_scene(ROOT / "scenes" / "jig.toml")
    sim = twin.simulate(scene, 1.0, seed=5, jig_pose="a")
    path = tmp_path_factory.mktemp("live") / "sim.lhc"
    write_capture(path, make_meta("twin", sim.rig_believed, sim.stations_believed,
                                  tick_hz=sim.tick_hz, counter_bits=sim.counter_bits,
                                  t0_ticks=sim.t0_ticks), sim.pulses)
    return path, sim, scene


def meta_for(scene):
    info = fw.board_info()
    return make_meta("test", scene.rig, scene.stations, tick_hz=info["tick_hz"],
                     counter_bits=info["counter_bits"], t0_ticks=None)


def same_pulses(a, b):
    return len(a) == len(b) and all(np.array_equal(a[n], b[n]) for n in fw.PULSE_DTYPE.names)


def test_pty_through_pyserial(capture, tmp_path):
    path, sim, scene = capture
    frames = capture_frames(path)
    master, slave = os.openpty()
    tty.setraw(slave)  # a terminal's line discipline would eat ^C, ^D, CR: a port is raw
    try:
        writer = threading.Thread(target=stream, args=(frames, lambda b: os.write(master, b)),
                                  kwargs={"speed": 20.0}, daemon=True)
        stop_at = time.monotonic() + 30
        out = tmp_path / "rec.lhc"
        stats, reader = record(serial_chunks(os.ttyname(slave), 921600,
                                             lambda: time.monotonic() > stop_at, writer.start),
                               out, meta_for(scene), max_frames=len(frames), quiet=True)
        writer.join(5)
    finally:
        os.close(master)
        os.close(slave)
    assert stats.frames == len(frames)
    assert reader["crc_errors"] == 0 and reader["lost"] == 0
    assert same_pulses(read_capture(out).pulses, sim.pulses)


def test_udp_loopback(capture, tmp_path):
    path, sim, scene = capture
    frames = capture_frames(path)
    port = {}
    ready = threading.Event()

    def on_ready(addr):
        port["n"] = addr[1]
        ready.set()

    out = tmp_path / "udp.lhc"
    stop_at = time.monotonic() + 30
    result = {}

    def run():
        result["r"] = record(udp_chunks("127.0.0.1:0", lambda: time.monotonic() > stop_at, on_ready),
                             out, meta_for(scene), max_frames=len(frames), quiet=True)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    assert ready.wait(5)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stream(frames, lambda b: sock.sendto(b, ("127.0.0.1", port["n"])), speed=20.0)
    sock.close()
    t.join(30)
    stats, reader = result["r"]
    assert stats.frames == len(frames) and reader["lost"] == 0
    assert same_pulses(read_capture(out).pulses, sim.pulses)


def test_corrupted_stream_keeps_intact_frames(capture, tmp_path):
    path, sim, scene = capture
    frames = [f for _, f in capture_frames(path)]
    rng = np.random.default_rng(1)
    damaged = set(rng.choice(np.arange(1, len(frames)), size=5, replace=False).tolist())
    chunks = []
    for i, f in enumerate(frames):
        if i in damaged:
            b = bytearray(f)
            b[len(b) // 2] ^= 0x10       # a bit flip inside the frame
            b[len(b) // 2] = b[len(b) // 2] or 0x5A
            f = bytes(b)
        chunks.append(f)
        if i % 7 == 3:
            chunks.append(b"\x13\x37garbage")  # inserted garbage between frames
    out = tmp_path / "bad.lhc"
    stats, reader = record(iter(chunks), out, meta_for(scene), quiet=True)
    assert stats.frames == len(frames) - len(damaged)
    assert reader["crc_errors"] + reader["framing_errors"] >= len(damaged)
    assert reader["lost"] >= len(damaged)  # the sequence numbers tell the host what it lost


def _lhtwin(*args):
    return subprocess.Popen([sys.executable, "-m", "lhtwin.cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_record_command_stops_on_signal(capture, tmp_path, sig):
    path, sim, _ = capture
    frames = capture_frames(path)
    port = _free_udp_port()
    out = tmp_path / "cli.lhc"
    proc = _lhtwin("record", "--udp", f"127.0.0.1:{port}", "-o", out)
    deadline = time.monotonic() + 20
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    # the socket is bound before META is written (lighthouse.live.udp_chunks)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    half = frames[: len(frames) // 2]
    stream(half, lambda b: sock.sendto(b, ("127.0.0.1", port)), speed=20.0)
    sock.close()
    time.sleep(0.5)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=20)
    cap = read_capture(out)  # readable after Ctrl-C and after a kill: every complete frame kept
    n_pulse_frames = sum(1 for _, f in half)
    assert len(cap.pulses) == sum(len(fw.FrameReader().feed(f)[0][2]) // 8 for _, f in half)
    if sig == signal.SIGINT:
        assert proc.returncode == 0, err
        assert "Traceback" not in err and f"{n_pulse_frames} frames" in err


def test_cut_capture_keeps_complete_frames(capture, tmp_path):
    path, sim, _ = capture
    data = path.read_bytes()
    for cut in (len(data) - 1, len(data) // 2, len(data) // 3 + 11):
        p = tmp_path / f"cut{cut}.lhc"
        p.write_bytes(data[:cut])
        cap = read_capture(p)
        n = len(cap.pulses)
        assert n > 0 and same_pulses(cap.pulses, sim.pulses[:n])
        assert cap.truncated_bytes > 0


def _pty_speed(fd) -> int:
    import termios
    return termios.tcgetattr(fd)[5]     # ospeed


def test_record_and_stream_at_the_boards_rate_over_a_pty(capture, tmp_path):
    """lhtwin record --serial and lhtwin stream --serial open the port at the board's rate
    (LH_UART_BAUD, one constant in lh_wire.h), not a guess: a real board sends at it."""
    import termios

    baud = fw.UART_BAUD
    assert baud == 2_000_000
    want = getattr(termios, f"B{baud}")
    path, sim, scene = capture
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    # stream: the twin as the board, writing at the board's rate into a pty
    m2, s2 = os.openpty()
    tty.setraw(s2)
    try:
        run = subprocess.run([sys.executable, "-m", "lhtwin.cli", "stream", str(path),
                              "--serial", os.ttyname(s2), "--speed", "0"], env=env,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        assert _pty_speed(s2) == want
        os.set_blocking(m2, False)
        got = b""
        while True:
            try:
                part = os.read(m2, 65536)
            except BlockingIOError:
                break
            if not part:
                break
            got += part
        assert got == b"".join(f for _, f in capture_frames(path))
    finally:
        os.close(m2)
        os.close(s2)
    # record: the host reading a board through a serial port at the board's rate
    master, slave = os.openpty()
    tty.setraw(slave)
    out = tmp_path / "rec.lhc"
    try:
        proc = subprocess.Popen([sys.executable, "-m", "lhtwin.cli", "record", "--serial",
                                 os.ttyname(slave), "--seconds", "20", "--frames",
                                 str(len(capture_frames(path))), "-o", str(out)], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 15
        while _pty_speed(slave) != want and time.monotonic() < deadline:
            time.sleep(0.05)       # the recorder has opened the port (pyserial set its rate)
        assert _pty_speed(slave) == want
        time.sleep(0.2)
        stream(capture_frames(path), lambda b: os.write(master, b), speed=0)
        stdout, stderr = proc.communicate(timeout=30)
        assert proc.returncode == 0, stderr
    finally:
        os.close(master)
        os.close(slave)
    assert same_pulses(read_capture(out).pulses, sim.pulses)

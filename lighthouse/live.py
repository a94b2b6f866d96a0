"""Live board streams: record from a serial port or UDP, and stream a capture as a board would.

`record` passes every byte through the firmware's frame reader (the same C code a board's
peer would use), writes each intact frame to the capture as it arrives and counts what it
dropped; a recording killed mid-write keeps every complete frame, because a capture is a
sequence of self-delimited frames.  `stream` plays a capture's frames back in real time into
a serial port, a pseudo-terminal or a UDP socket: the twin standing in for a board.
"""
from __future__ import annotations

import os
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import firmware as fw
from .capture import META_EVERY_FRAMES, FrameWriter, SeqGaps, parse_status
from .errors import EnvironmentProblem, InputError

#: Receive buffer asked for (the kernel caps it at net.core.rmem_max): room for bursts.
UDP_RCVBUF_BYTES = 4 << 20


@dataclass
class RecordStats:
    frames: int = 0
    pulses: int = 0
    bytes_in: int = 0
    by_type: dict = field(default_factory=dict)
    started: float = field(default_factory=time.monotonic)

    def line(self, reader_stats: dict) -> str:
        dt = max(time.monotonic() - self.started, 1e-9)
        drops = {k: v for k, v in reader_stats.items() if v and k != "frames_ok"}
        return (f"{self.frames} frames ({self.frames / dt:.1f}/s), {self.pulses} pulses "
                f"({self.pulses / dt:.0f}/s), {self.bytes_in} bytes; dropped: {drops or 'none'}")


def parse_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:  # 0: any free port
        raise InputError(None, "--udp", f"expected HOST:PORT, got {text!r}")
    return host or "0.0.0.0", int(port)


def serial_chunks(port: str, baud: int, stop, ready=None):
    """Byte chunks from a serial port until stop().  The port is open when this returns
    (opening discards what arrived before, as a port does); ready() is called then."""
    import serial  # pyserial

    try:
        ser = serial.Serial(port, baudrate=baud, timeout=0.05)
    except (serial.SerialException, OSError) as e:
        raise EnvironmentProblem(port, None, f"cannot open serial port: {e}") from None
    if ready is not None:
        ready()

    def chunks():
        with ser:
            while not stop():
                try:
                    data = ser.read(4096)
                except serial.SerialException as e:
                    print(f"{port}: serial port closed: {e}", file=sys.stderr)
                    return
                if data:
                    yield data
    return chunks()


class _UdpChunks:
    """Datagrams from a bound socket until stop(); os_drops() tells how many the kernel
    dropped because its receive buffer was full (Linux: /proc/net/udp), at the end too."""

    def __init__(self, sock, stop):
        self.sock, self.stop = sock, stop
        self.inode = os.fstat(sock.fileno()).st_ino
        self._drops = None

    def __iter__(self):
        try:
            while not self.stop():
                try:
                    data = self.sock.recv(65535)
                except socket.timeout:
                    continue
                yield data
        finally:
            self._drops = self._read_drops()   # while the socket is still listed
            self.sock.close()

    def os_drops(self) -> int | None:
        return self._drops if self.sock.fileno() < 0 else self._read_drops()

    def _read_drops(self) -> int | None:
        try:
            with open("/proc/net/udp") as f:
                for line in f:
                    cols = line.split()
                    if len(cols) > 12 and cols[9] == str(self.inode):
                        return int(cols[12])
        except (OSError, ValueError):
            pass
        return None


def udp_chunks(hostport: str, stop, ready=None):
    """Datagrams from HOST:PORT until stop().  The socket is bound when this returns, so
    nothing sent after it is missed; ready((host, port)) is called then (port 0: any)."""
    host, port = parse_hostport(hostport)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise EnvironmentProblem(hostport, "--udp", f"cannot listen for UDP: "
                                 f"{e.strerror or e}") from None
    sock.settimeout(0.05)
    if ready is not None:
        ready(sock.getsockname())
    return _UdpChunks(sock, stop)


def record(chunks, out_path, meta: dict, *, max_frames: int | None = None,
           status_every_s: float = 0.5, quiet: bool = False,
           force: bool = False) -> tuple[RecordStats, dict]:
    """Write META, then every intact frame from the byte chunks, flushed as it arrives, with
    a copy of META every META_EVERY_FRAMES frames and at the end (WIRE.md).  An existing
    file is never overwritten unless force.

    Returns the counts and the wire statistics: the reader's, every gap in the board's
    sequence numbers (lost, duplicates, late), the bytes of a frame cut off at the end
    (truncated_bytes), datagrams the OS dropped (os_drops) and frames a board's STATUS says
    it sent that never arrived (missing_by_status).  Raises InputError for an existing
    output without force."""
    reader = fw.FrameReader()
    stats = RecordStats()
    gaps = SeqGaps()
    writer = FrameWriter()
    first_status = last_status = None
    last = 0.0
    out_path = Path(out_path)
    try:
        out = out_path.open("wb" if force else "xb")
    except FileExistsError:
        raise InputError(out_path, "-o", "exists: a recording is never overwritten; choose "
                         "another name or pass --force") from None
    with out:
        out.write(writer.meta(meta))
        out.flush()
        try:
            for chunk in chunks:
                stats.bytes_in += len(chunk)
                frames = reader.feed(chunk)
                for ftype, seq, payload in frames:
                    if ftype == fw.FRAME_META:
                        continue  # a board never sends META; a replayed capture's own is dropped
                    if not gaps.add(seq):
                        continue  # the same frame again: kept once
                    out.write(fw.encode_frame(ftype, seq, payload))
                    stats.frames += 1
                    stats.by_type[ftype] = stats.by_type.get(ftype, 0) + 1
                    if ftype == fw.FRAME_PULSES:
                        stats.pulses += len(payload) // fw.PULSE_DTYPE.itemsize
                    elif ftype == fw.FRAME_STATUS:
                        st = parse_status(payload)
                        if st is not None:
                            first_status = first_status or (st, stats.frames)
                            last_status = (st, stats.frames)
                    if stats.frames % META_EVERY_FRAMES == 0:
                        out.write(writer.meta(meta))
                if frames:
                    out.flush()
                now = time.monotonic()
                if not quiet and now - last > status_every_s:
                    print("\r" + stats.line(_wire(reader, gaps)), end="", file=sys.stderr,
                          flush=True)
                    last = now
                if max_frames is not None and stats.frames >= max_frames:
                    break
        except KeyboardInterrupt:
            pass  # Ctrl-C: stop cleanly, keep what was written
        finally:
            out.write(writer.meta(meta))
            out.flush()
    wire = _wire(reader, gaps)
    drops = getattr(chunks, "os_drops", lambda: None)()
    if drops:
        wire["os_drops"] = drops
    if last_status is not None and last_status is not first_status:
        # between two STATUS frames the board's frames_sent grew by what it sent
        sent = (last_status[0]["frames_sent"] - first_status[0]["frames_sent"]) & 0xFFFFFFFF
        missing = sent - (last_status[1] - first_status[1])
        if missing > 0:
            wire["missing_by_status"] = missing
    if not quiet:
        print("\r" + stats.line(wire), file=sys.stderr)
    return stats, wire


def _wire(reader: "fw.FrameReader", gaps: SeqGaps) -> dict:
    return {**reader.stats, **gaps.stats(), "truncated_bytes": reader.pending}


def capture_frames(path) -> list[tuple[float, bytes]]:
    """(time in s of the frame's last pulse, encoded frame) for each non-META frame."""
    from .capture import read_capture

    cap = read_capture(path)
    hz, bits = cap.tick_hz, cap.counter_bits
    data = Path(path).read_bytes()
    reader = fw.FrameReader()
    out, elapsed, prev = [], 0.0, None
    for ftype, seq, payload in reader.feed(data):
        if ftype == fw.FRAME_META:
            continue
        t = elapsed
        if ftype == fw.FRAME_PULSES and len(payload) >= 8:
            tick = int.from_bytes(payload[-8:-4], "little")
            if prev is not None:
                step = (tick - prev) % (1 << bits)
                if step < (1 << (bits - 1)):
                    elapsed += step / hz
            prev = tick
            t = elapsed
        out.append((t, fw.encode_frame(ftype, seq, payload)))
    return out


def stream(frames: list[tuple[float, bytes]], write, *, speed: float = 1.0, stop=lambda: False):
    """Send frames through write(bytes), paced by their times (speed 0: as fast as possible)."""
    start = time.monotonic()
    for t, frame in frames:
        if stop():
            return
        if speed > 0:
            delay = start + t / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        write(frame)


def open_writer(serial_port=None, baud=None, udp=None, pty=False):
    """A write(bytes) function for the chosen output, and a closer.  baud: the serial rate,
    default the board's (firmware.UART_BAUD, LH_UART_BAUD in lh_wire.h)."""
    if pty:
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)  # bytes, not a terminal's lines: no echo, no ^C/^D/CR handling
        print(f"streaming on {os.ttyname(slave)}", flush=True)
        return (lambda b: os.write(master, b)), (lambda: (os.close(master), os.close(slave)))
    if udp:
        host, port = parse_hostport(udp)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        return (lambda b: sock.sendto(b, (host, port))), sock.close
    import serial

    try:
        ser = serial.Serial(serial_port, baudrate=baud or fw.UART_BAUD, write_timeout=5)
    except (serial.SerialException, OSError) as e:
        raise InputError(serial_port, None, f"cannot open serial port: {e}") from None
    return ser.write, ser.close

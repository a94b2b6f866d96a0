"""The firmware decoder's cost per pulse on the real capture, counted by callgrind.

    python experiments/bench_decoder.py [--rec REC.gz] [--cc gcc] [--keep DIR]

Builds firmware/tests/host/bench_replay.c with the decoder core (firmware/src/lh_*.c) at
-O2, as a release would, writes the recording's pulses as raw lh_pulse_t records, and runs
the replay under `valgrind --tool=callgrind` twice:
  whole   every instruction; the inclusive cost of lh_decoder_push / all pulses
  locked  collecting only inside lh_bench_locked (the pulses from the first one after the
          decoder locked on): inclusive lh_decoder_push / those pulses
Baseline in the same run: lh_bench_baseline, a trivial pass over the same records (a sum
per channel), so the ratio says how many "trivial passes" one decode costs.  Frame pops
(the consumer's copy) are outside lh_decoder_push and not counted.

Targets (issue): <= 80 instructions per pulse while locked, <= 150 over the whole capture.
Needs gcc (or --cc), valgrind and callgrind_annotate; prints the figures and exits 0 also
when a target is missed (the figures are the result).
"""
from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware"
DEFAULT_REC = ROOT.parent / "shared" / "data" / "libsurvive-lh1" / "hmd.rec.gz"
TARGET_LOCKED, TARGET_WHOLE = 80.0, 150.0


def build(cc: str, out: Path) -> Path:
    exe = out / "bench_replay"
    srcs = sorted(str(p) for p in (FW / "src").glob("lh_*.c"))
    icf = ["-fno-ipa-icf"] if "gcc" in Path(cc).name else []   # keep the 3 loops apart
    cmd = [cc, "-std=c11", "-O2", "-g", *icf, "-I", str(FW / "include"), "-o", str(exe), *srcs,
           str(FW / "tests/host/bench_replay.c")]
    subprocess.run(cmd, check=True)
    return exe


def write_pulses(rec_path: Path, out: Path) -> tuple[Path, int, int, int]:
    """Raw records of the recording's HMD pulses; (file, n, first locked index, channels)."""
    sys.path.insert(0, str(ROOT))
    from lighthouse.firmware import Decoder
    from lighthouse.libsurvive import read_recording
    rec = read_recording(rec_path, "HMD")
    f = out / "pulses.bin"
    rec.pulses.tofile(f)
    dec = Decoder(tick_hz=48_000_000, counter_bits=32, n_channels=rec.n_channels)
    first = len(rec.pulses)
    for i in range(len(rec.pulses)):            # one at a time: the exact index
        dec.feed(rec.pulses[i:i + 1])
        if dec.locked:
            first = i + 1
            break
    return f, len(rec.pulses), first, rec.n_channels


def inclusive(cg_file: Path) -> dict[str, int]:
    """function name -> inclusive instruction count (callgrind_annotate --inclusive=yes)."""
    txt = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", str(cg_file)],
                         check=True, capture_output=True, text=True).stdout
    out: dict[str, int] = {}
    for line in txt.splitlines():
        m = re.match(r"\s*([\d,]+)\s+\([^)]*\)\s+\S*?:(\w+)\s", line + " ")
        if m:
            name = m.group(2)
            out[name] = max(out.get(name, 0), int(m.group(1).replace(",", "")))
    return out


def callgrind(exe: Path, args: list[str], out: Path, extra: list[str]) -> dict[str, int]:
    cg = out / f"callgrind.{len(list(out.glob('callgrind.*')))}.out"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}", *extra,
                    str(exe), *args], check=True, capture_output=True, text=True)
    return inclusive(cg)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rec", type=Path, default=DEFAULT_REC)
    ap.add_argument("--cc", default="gcc")
    ap.add_argument("--keep", type=Path, default=None, help="keep the build and callgrind files here")
    a = ap.parse_args()
    for tool in ("valgrind", "callgrind_annotate", a.cc):
        if not shutil.which(tool):
            print(f"missing {tool}", file=sys.stderr)
            return 2
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_decoder_"))
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        exe = build(a.cc, tmp)
        pulses, n, first, n_ch = write_pulses(a.rec, tmp)
        args = [str(pulses), "48000000", str(n_ch), str(first)]
        run = subprocess.run([str(exe), *args], check=True, capture_output=True, text=True)
        whole = callgrind(exe, args, tmp, [])
        locked = callgrind(exe, args, tmp, ["--toggle-collect=lh_bench_locked"])
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)
    push_whole = whole["lh_decoder_push"] / n
    push_locked = locked["lh_decoder_push"] / (n - first)
    base = whole["lh_bench_baseline"] / n
    print(f"recording {a.rec.name}: {n} pulses, locked from pulse {first}; {run.stdout.strip()}")
    print(f"build: {a.cc} -O2, callgrind, inclusive lh_decoder_push")
    print(f"whole capture : {push_whole:7.1f} instructions/pulse  (target <= {TARGET_WHOLE:.0f}: "
          f"{'met' if push_whole <= TARGET_WHOLE else 'MISSED'})")
    print(f"while locked  : {push_locked:7.1f} instructions/pulse  (target <= {TARGET_LOCKED:.0f}: "
          f"{'met' if push_locked <= TARGET_LOCKED else 'MISSED'})")
    print(f"baseline      : {base:7.1f} instructions/pulse  (trivial pass over the records)")
    print(f"ratio         : whole {push_whole / base:.1f}x, locked {push_locked / base:.1f}x the baseline")
    return 0


if __name__ == "__main__":
    sys.exit(main())

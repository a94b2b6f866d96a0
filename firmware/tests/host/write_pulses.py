"""Write a libsurvive recording's pulses as raw lh_pulse_t records for bench_replay.c.

    python firmware/tests/host/write_pulses.py REC.gz OUT.bin [device]
Prints the pulse count and the index of the first pulse after the decoder locked.
"""
import sys

import numpy as np

from lighthouse.firmware import Decoder
from lighthouse.libsurvive import read_recording


def main() -> None:
    rec = read_recording(sys.argv[1], sys.argv[3] if len(sys.argv) > 3 else "HMD")
    rec.pulses.tofile(sys.argv[2])
    dec = Decoder(tick_hz=48_000_000, counter_bits=32, n_channels=rec.n_channels)
    first = len(rec.pulses)
    for i in range(0, len(rec.pulses), 50):
        dec.feed(rec.pulses[i:i + 50])
        if dec.locked:
            first = i + 50
            break
    print(len(rec.pulses), first, rec.n_channels)


if __name__ == "__main__":
    main()

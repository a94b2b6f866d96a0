"""What every experiment shares: a simulated run through the capture file and the C decoder."""
from __future__ import annotations

from pathlib import Path

import twin
from lighthouse.capture import read_capture
from lighthouse.formats import read_truth, write_angles
from lighthouse.pipeline import decode_capture
from twin.run import write_run


def capture_and_decode(scene, seconds: float, seed: int, out, stem: str, *,
                       ideal: bool = False, jig_pose: str | None = None,
                       start_time_s: float = 0.0, extra: dict | None = None,
                       faults=None, edit=None):
    """Twin -> capture file -> read back -> C decoder, as `lhtwin simulate` and `decode` do.

    faults: twin.Faults injected by the twin; edit: SimResult -> SimResult applied to the
    record stream before it is written (what the board's transport does to it: records lost,
    a narrower counter).  Writes <stem>.lhc with its truth sidecars (twin.run.write_run) and
    .angles.csv in out; returns (capture, decoded, truth track, sim, truth path)."""

    out = Path(out)
    sim = twin.simulate(scene, seconds, seed=seed, ideal=ideal, jig_pose=jig_pose,
                        start_time_s=start_time_s, faults=faults)
    if edit is not None:
        sim = edit(sim)
    files = write_run(sim, scene, out / f"{stem}.lhc", seed=seed, ideal=ideal, jig_pose=jig_pose,
                      motion=scene.motion, extra=extra)
    cap = read_capture(files.capture)
    dec = decode_capture(cap)
    write_angles(out / f"{stem}.angles.csv", dec.angles)
    return cap, dec, read_truth(files.truth), sim, files.truth

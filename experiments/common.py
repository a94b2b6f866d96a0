"""What every experiment shares: a simulated run through the capture file and the C decoder."""
from __future__ import annotations

from pathlib import Path

import twin
from lighthouse.capture import read_capture
from lighthouse.formats import read_truth, sidecar, write_angles, write_json
from lighthouse.pipeline import angles_meta, decode_capture
from twin.run import write_run


def capture_and_decode(scene, seconds: float, seed: int, out, stem: str, *,
                       ideal: bool = False, jig_pose: str | None = None,
                       start_time_s: float = 0.0, extra: dict | None = None,
                       station_seed: int | None = None, rig_seed: int | None = None,
                       faults=None, edit=None):
    """Twin -> capture file -> read back -> C decoder, as `lhtwin simulate` and `decode` do.

    station_seed: the room's seed (twin.simulate), for runs that must share one set of true
    stations; rig_seed: the rig's, for runs that must share one built rig; faults: twin.Faults
    injected by the twin; edit: SimResult -> SimResult applied to the record stream before it
    is written (what the board's transport does to it: records lost, a narrower counter).  Writes <stem>.lhc with its truth sidecars (twin.run.write_run)
    and .angles.csv in out; returns (capture, decoded, truth track, sim, truth path)."""

    out = Path(out)
    sim = twin.simulate(scene, seconds, seed=seed, ideal=ideal, jig_pose=jig_pose,
                        start_time_s=start_time_s, station_seed=station_seed, rig_seed=rig_seed,
                        faults=faults)
    if edit is not None:
        sim = edit(sim)
    files = write_run(sim, scene, out / f"{stem}.lhc", seed=seed, ideal=ideal, jig_pose=jig_pose,
                      motion=scene.motion, extra=extra)
    cap = read_capture(files.capture)
    dec = decode_capture(cap)
    write_angles(out / f"{stem}.angles.csv", dec.angles)
    write_json(sidecar(out / f"{stem}.angles.csv", ".meta.json"), angles_meta(cap, dec, files.capture))
    return cap, dec, read_truth(files.truth), sim, files.truth

"""A simulated run on disk: the capture (.lhc) and its truth sidecars, written one way for
`lhtwin simulate` and every experiment (docs/design.md, "Truth")."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lighthouse.capture import make_meta, write_capture
from lighthouse.formats import sidecar, write_json, write_truth

from .simulate import SimResult
from .truthfile import write_pulse_truth


@dataclass(frozen=True)
class RunFiles:
    capture: Path
    truth: Path
    pulses: Path
    stations_true: Path
    n_bytes: int


def write_run(sim: SimResult, scene, capture_path, *, seed: int, ideal: bool = False,
              jig_pose: str | None = None, motion: str | None = None,
              extra: dict | None = None) -> RunFiles:
    """The board's bytes with the META the user believes, and beside them the truth the twin
    knows: <stem>.truth.csv, <stem>.pulses.csv and <stem>.stations_true.json."""
    capture_path = Path(capture_path)
    sigma = 0.0 if ideal else scene.noise.sweep_angle_sigma_rad
    meta = make_meta("twin", sim.rig_believed, sim.stations_believed, tick_hz=sim.tick_hz,
                     counter_bits=sim.counter_bits, t0_ticks=sim.t0_ticks,
                     extra={"scene": str(scene.path), "seed": seed, "ideal": ideal,
                            "jig_pose": jig_pose, "angle_noise_sigma_rad": sigma,
                            **({"motion": str(motion)} if motion else {}), **(extra or {})})
    n_bytes = write_capture(capture_path, meta, sim.pulses)
    files = RunFiles(capture_path, sidecar(capture_path, ".truth.csv"),
                     sidecar(capture_path, ".pulses.csv"),
                     sidecar(capture_path, ".stations_true.json"), n_bytes)
    t = sim.node_truth
    write_truth(files.truth, t.times, t.names, t.positions, t.quats)
    write_pulse_truth(files.pulses, sim.pulse_truth)
    write_json(files.stations_true,
               {"stations": [s.to_dict() for s in sim.stations_true],
                "rig": sim.rig_true.to_dict(), "angle_noise_sigma_rad": sigma})
    return files

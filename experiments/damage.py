"""Damaged captures: does every intact pulse survive, and is no angle wrong?

A simulated capture (the jig, one static pose, every error source on) is damaged at random,
many times over: bit flips at 1e-5 and 1e-4 per bit, bit flips aimed at the META frames,
truncation, inserted garbage, duplicated and deleted frames.  Each damaged file goes through
the real reader and decoder (lighthouse.capture.read_capture -> lighthouse/firmware.py ->
firmware/src), exactly as `lhtwin decode` runs them, without --rig/--stations: META must be
recovered from its copies.  Per damage it measures

  intact fraction = intact pulses read back / intact pulses present
      (a pulse is intact when its frame's bytes, delimiters included, are all untouched;
       target 1.0, META damage included),
  invented pulses = pulses read back that the capture never had (target 0),
  wrong angles    = decoded angles off their photodiode/station/rotor's true angle by more
      than WRONG_RAD (30 sigma of the stations' noise; the pose is static, so every
      angle of one photodiode, station and rotor is the same up to noise) (target 0).

Not in CI (a minute or two):  python -m experiments.damage --trials 1000 --json damage.json
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import twin
from lighthouse import config
from lighthouse import firmware as fw
from lighthouse.capture import FrameWriter, capture_bytes, make_meta, read_capture
from lighthouse.errors import InputError
from lighthouse.pipeline import decode_capture

ROOT = Path(__file__).resolve().parent.parent
#: 30 sigma of the twin's 65 urad angle noise: an angle this far off is wrong, not noisy.
WRONG_RAD = 2e-3
KINDS = ("flip 1e-5", "flip 1e-4", "flip META", "truncate", "garbage", "duplicate", "delete")


@dataclass
class Segment:
    data: bytes
    frame: int | None   # index of the original frame, None for garbage
    intact: bool


def split_frames(data: bytes) -> list[bytes]:
    """The capture's frames, each with its own two delimiters (0x00 body 0x00)."""
    return [b"\x00" + body + b"\x00" for body in data.split(b"\x00") if body]


def _where(segs: list[Segment], pos: int) -> tuple[int, int]:
    for i, s in enumerate(segs):
        if pos < len(s.data):
            return i, pos
        pos -= len(s.data)
    return len(segs), 0


def damage(frames: list[bytes], kind: str, rng: np.random.Generator,
           meta_frames: np.ndarray) -> list[Segment]:
    segs = [Segment(f, i, True) for i, f in enumerate(frames)]
    total = sum(len(f) for f in frames)
    if kind.startswith("flip"):
        if kind == "flip META":   # one bit in every frame of the first copy, one in others
            copy_len = int(np.argmax(np.diff(meta_frames) > 1)) + 1
            first = meta_frames[:copy_len]
            others = rng.choice(meta_frames[copy_len:], size=int(rng.integers(1, copy_len + 1)),
                                replace=False)
            hits = [(int(i), int(rng.integers(8 * len(frames[i])))) for i in (*first, *others)]
        else:
            rate = float(kind.split()[1])
            bits = np.flatnonzero(rng.random(8 * total) < rate)
            hits = []
            for b in bits:
                i, off = _where(segs, int(b) // 8)
                hits.append((i, off * 8 + int(b) % 8))
        for i, bit in hits:
            s = segs[i]
            buf = bytearray(s.data)
            buf[bit // 8] ^= 1 << (bit % 8)
            s.data, s.intact = bytes(buf), False
        return segs
    if kind == "truncate":
        i, off = _where(segs, int(rng.integers(1, total)))
        if off:
            segs[i].data, segs[i].intact = segs[i].data[:off], False
            return segs[:i + 1]
        return segs[:i]
    n = int(rng.integers(1, 6))
    for _ in range(n):
        if kind == "garbage":
            i, off = _where(segs, int(rng.integers(0, total)))
            junk = Segment(rng.bytes(int(rng.integers(1, 200))), None, False)
            if i < len(segs) and off:
                s = segs[i]
                segs[i:i + 1] = [Segment(s.data[:off], s.frame, False), junk,
                                 Segment(s.data[off:], s.frame, False)]
            else:
                segs.insert(i, junk)
        elif kind == "duplicate":
            i = int(rng.integers(0, len(segs)))
            segs.insert(i + 1, Segment(segs[i].data, segs[i].frame, segs[i].intact))
        elif kind == "delete":
            del segs[int(rng.integers(0, len(segs)))]
    return segs


def _key(p: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(p).view(np.uint64).ravel()


def run_damage(trials: int = 1000, seed: int = 0, seconds: float = 5.0, progress=True,
               single_meta: bool = False) -> dict:
    """single_meta: the baseline, one copy of META at the start only (as before copies)."""
    from tqdm import tqdm

    scene = config.load_scene(ROOT / "scenes" / "jig.toml")
    sim = twin.simulate(scene, seconds, seed=seed, jig_pose="b")
    meta = make_meta("twin", sim.rig_believed, sim.stations_believed, tick_hz=sim.tick_hz,
                     counter_bits=sim.counter_bits, t0_ticks=sim.t0_ticks)
    if single_meta:
        w = FrameWriter()
        data = w.meta(meta) + w.pulses(sim.pulses)
    else:
        data = capture_bytes(meta, sim.pulses)
    frames = split_frames(data)
    types = np.array([fw.cobs_decode(f[1:-1])[1] for f in frames])
    meta_frames = np.flatnonzero(types == fw.FRAME_META)
    pulses_of = {}
    for i in np.flatnonzero(types == fw.FRAME_PULSES):
        raw = fw.cobs_decode(frames[i][1:-1])
        pulses_of[int(i)] = _key(np.frombuffer(raw[6:-4], fw.PULSE_DTYPE))
    all_keys = _key(sim.pulses)
    rng = np.random.default_rng(seed)
    tmp = Path(tempfile.mkdtemp(prefix="lhdamage"))

    # the reference: the intact capture's angles, per channel/station/rotor
    ref_path = tmp / "ref.lhc"
    ref_path.write_bytes(data)
    ref = decode_capture(read_capture(ref_path)).angles
    ref_key = lambda a: np.char.add(np.char.add(a.photodiode.astype(str), "|"),  # noqa: E731
                                    np.char.add(a.station.astype(str), a.rotor.astype(str)))
    rk = ref_key(ref)
    median = {k: float(np.median(ref.angle[rk == k])) for k in np.unique(rk)}
    ref_dev = max(abs(a - median[k]) for a, k in zip(ref.angle, rk))

    rows = []
    bar = tqdm(total=trials, desc="damage", unit="capture", disable=not progress, file=sys.stderr)
    for t in range(trials):
        kind = KINDS[t % len(KINDS)]
        segs = damage(frames, kind, rng, meta_frames)
        path = tmp / "x.lhc"
        path.write_bytes(b"".join(s.data for s in segs))
        intact = {s.frame for s in segs if s.intact and s.frame in pulses_of}
        present = np.unique(np.concatenate([pulses_of[i] for i in intact])) if intact \
            else np.zeros(0, np.uint64)
        row = {"kind": kind, "present": int(len(present)), "recovered": 0, "invented": 0,
               "wrong": 0, "angles": 0, "meta_lost": False}
        try:
            cap = read_capture(path)
        except InputError as e:
            row["meta_lost"] = "META" in str(e)
            row["error"] = str(e)
            rows.append(row)
            bar.update()
            continue
        got = np.unique(_key(cap.pulses))
        row["recovered"] = int(np.isin(present, got).sum())
        row["invented"] = int((~np.isin(got, all_keys)).sum())
        ang = decode_capture(cap).angles
        k = ref_key(ang)
        expect = np.array([median.get(x, np.nan) for x in k])
        off = ~(np.abs(ang.angle - expect) <= WRONG_RAD)
        row["angles"], row["wrong"] = int(len(ang)), int(off.sum())
        dev = np.abs(ang.angle - expect)
        row["max_dev"] = float(np.nanmax(dev)) if len(dev) and np.isfinite(dev).any() else 0.0
        rows.append(row)
        bar.update()
    bar.close()
    shutil.rmtree(tmp, ignore_errors=True)

    def summary(sel):
        present = sum(r["present"] for r in sel)
        recovered = sum(r["recovered"] for r in sel)
        return {"trials": len(sel), "intact_present": present, "intact_recovered": recovered,
                "intact_fraction": recovered / present if present else None,
                "trials_below_100pct": sum(r["recovered"] < r["present"] for r in sel),
                "meta_lost": sum(bool(r["meta_lost"]) and r["present"] > 0 for r in sel),
                "invented_pulses": sum(r["invented"] for r in sel),
                "angles": sum(r["angles"] for r in sel),
                "wrong_angles": sum(r["wrong"] for r in sel),
                "max_dev_rad": max((r.get("max_dev", 0.0) for r in sel), default=0.0)}

    return {"capture_bytes": len(data), "single_meta": single_meta, "frames": len(frames), "meta_frames": int(len(meta_frames)),
            "seconds": seconds, "seed": seed, "wrong_rad": WRONG_RAD,
            "reference_max_dev_rad": float(ref_dev), "reference_angles": int(len(ref)),
            "all": summary(rows),
            "by_kind": {kind: summary([r for r in rows if r["kind"] == kind]) for kind in KINDS},
            "failures": [r for r in rows if r["recovered"] < r["present"] or r["wrong"]
                         or r["invented"]][:20]}


def format_damage(r: dict) -> str:
    lines = [f"{r['all']['trials']} damaged copies of a {r['capture_bytes']}-byte capture "
             f"({r['frames']} frames, {r['meta_frames']} of them META); reference: "
             f"{r['reference_angles']} angles, max deviation {r['reference_max_dev_rad']:.2g} rad",
             f"{'damage':<10} {'trials':>6} {'intact':>9} {'fraction':>9} {'<100%':>6} "
             f"{'META lost':>9} {'invented':>8} {'angles':>8} {'wrong':>6} {'max dev':>8}"]
    for name, s in [*r["by_kind"].items(), ("all", r["all"])]:
        frac = "-" if s["intact_fraction"] is None else f"{s['intact_fraction']:.6f}"
        lines.append(f"{name:<10} {s['trials']:>6} {s['intact_present']:>9} {frac:>9} "
                     f"{s['trials_below_100pct']:>6} {s['meta_lost']:>9} "
                     f"{s['invented_pulses']:>8} {s['angles']:>8} {s['wrong_angles']:>6} "
                     f"{s['max_dev_rad']:>8.2g}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.damage", description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=5.0, help="simulated seconds of the capture")
    p.add_argument("--single-meta", action="store_true",
                   help="baseline: one copy of META at the start only")
    p.add_argument("--json", help="write the figures as JSON")
    a = p.parse_args(argv)
    r = run_damage(a.trials, a.seed, a.seconds, single_meta=a.single_meta)
    print(format_damage(r))
    if a.json:
        from lighthouse.formats import write_json
        write_json(a.json, r)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""libsurvive recordings (`.rec.gz` / `.rec`): real Lighthouse V1 pulses, and libsurvive's
own angles to check the firmware decoder against.

Line kinds used (libsurvive `src/survive_recording.c`; see
`../shared/data/libsurvive-lh1/README.md`):
  `<t> <dev> C <sensor> <start_ticks> <length_ticks>`  raw pulse, 48 MHz, 32-bit counter
  `<t> <dev> A <sensor> <acode> <timecode> <length_s> <angle_rad> <lh>`  libsurvive's angle;
        timecode is the pulse's start tick, acode bit 0 the axis
  `<t> <dev> CONFIG <json>`  device configuration (photodiode count)

Station mapping.  The decoder numbers stations by flash position in the slot (0 = first).
libsurvive's `disambiguator_statebased.c` state table puts its lighthouse 1 ("B") at tick 0
of a slot group and lighthouse 0 ("A/c") at tick 20000, i.e. `lh = 1 - station` for two
stations (`lh = 0` for a single mode-A station).  compare_libsurvive() uses that rule and
also reports the data-driven check (how many matches each mapping would give).
"""
from __future__ import annotations

import gzip
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

from .firmware import PULSE_DTYPE, PULSE_F_WIDTH_SATURATED, Decoder

LIBSURVIVE_TICK_HZ = 48_000_000
LIBSURVIVE_COUNTER_BITS = 32

ANGLE_DTYPE = np.dtype([("sensor", "<i4"), ("acode", "<i4"), ("timecode", "<u4"),
                        ("length_s", "<f8"), ("angle", "<f8"), ("lh", "<i4")])


@dataclass
class Recording:
    device: str
    n_channels: int
    pulses: np.ndarray   # PULSE_DTYPE, in file order
    angles: np.ndarray   # ANGLE_DTYPE, libsurvive's A lines, in file order
    config: dict | None
    devices: list[str]


def _open(path: Path):
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
    return gzip.open(path, "rt") if gz else open(path, "rt")


def _channels_from_config(cfg: dict | None) -> int | None:
    if not cfg:
        return None
    lc = cfg.get("lighthouse_config") or {}
    for key in ("modelPoints", "channelMap", "modelNormals"):
        v = lc.get(key)
        if isinstance(v, list) and v:
            return len(v)
    return None


def read_recording(path, device: str = "HMD") -> Recording:
    """Pulses (C lines), reference angles (A lines) and channel count of one device."""
    pulses, angles, cfg, devices = [], [], None, []
    seen = set()
    try:
        with _open(path) as f:
            for lineno, line in enumerate(f, start=1):
                parts = line.split(None, 3)
                if len(parts) < 3:
                    continue
                dev, kind = parts[1], parts[2]
                if dev not in seen:
                    seen.add(dev)
                    devices.append(dev)
                if dev != device:
                    continue
                if kind == "CONFIG":
                    if cfg is None and len(parts) > 3:
                        try:
                            cfg = json.loads(parts[3])
                        except json.JSONDecodeError:
                            cfg = None
                    continue
                try:
                    if kind == "C":
                        s, r, w = parts[3].split()[:3]
                        pulses.append((int(s), int(r), int(w)))
                    elif kind == "A":
                        a = parts[3].split()
                        angles.append((int(a[0]), int(a[1]), int(a[2]), float(a[3]),
                                       float(a[4]), int(a[5])))
                except (ValueError, IndexError):
                    raise InputError(path, f"line {lineno}", f"malformed {kind} line: "
                                     f"{line.strip()[:80]!r}") from None
    except EOFError:   # a .gz cut off mid-write: keep every line before the cut, and say so
        print(f"warning: {path}: the recording ends mid-stream (truncated .gz); "
              f"using the {len(pulses)} pulses before the cut", file=sys.stderr)
    except (OSError, UnicodeDecodeError) as e:   # not gzip, or corrupt
        raise InputError(path, None, f"cannot read the recording: {e}") from None
    if not pulses:
        raise InputError(path, "device", f"no C (pulse) lines for device {device!r}; "
                         f"devices in the recording: {devices or 'none'}")
    raw = np.array(pulses, dtype=np.int64).reshape(-1, 3)
    p = np.zeros(len(raw), PULSE_DTYPE)
    p["rise"] = (raw[:, 1] & 0xFFFFFFFF).astype(np.uint32)
    sat = raw[:, 2] > 0xFFFF
    p["width"] = np.minimum(raw[:, 2], 0xFFFF).astype(np.uint16)
    p["flags"] = np.where(sat, PULSE_F_WIDTH_SATURATED, 0).astype(np.uint8)
    p["channel"] = np.clip(raw[:, 0], 0, 255).astype(np.uint8)
    ang = np.array(angles, dtype=ANGLE_DTYPE) if angles else np.zeros(0, ANGLE_DTYPE)
    n_ch = _channels_from_config(cfg)
    if n_ch is None:
        n_ch = int(raw[:, 0].max()) + 1 if len(raw) else 1
    return Recording(device, int(n_ch), p, ang, cfg, devices)


def decode_recording(rec: Recording, n_stations: int = 2):
    # centre_floor: libsurvive takes the pulse centre at whole ticks; matching its convention
    # is what makes a difference an error rather than a rounding.  rate_correction off:
    # libsurvive uses the nominal rotor period (the capture's clock is ~-6 ppm off, up to
    # 7.6e-5 rad of difference with the decoder's correction on).
    dec = Decoder(tick_hz=LIBSURVIVE_TICK_HZ, counter_bits=LIBSURVIVE_COUNTER_BITS,
                  n_channels=rec.n_channels, n_stations=n_stations, centre_floor=True,
                  rate_correction=False)
    frames = dec.feed(rec.pulses)
    frames = frames + dec.flush()
    return dec, frames


def station_to_lh(station: int, n_stations: int = 2) -> int:
    """libsurvive's lighthouse index of the decoder's station (flash position)."""
    return 0 if n_stations == 1 else (n_stations - 1 - station)


def _decoded_table(frames, station_map) -> np.ndarray:
    """(n, 5) int64: channel, lh, axis, centre tick, row index; plus angles."""
    idx = np.nonzero(frames.valid)
    fi, ch, st, ax = idx
    lh = np.asarray(station_map)[st]
    return np.stack([ch, lh, ax, frames.t_hit[idx].astype(np.int64)], axis=1), \
        frames.angle[idx].astype(np.float64)


def _match(ref_keys: np.ndarray, dec_keys: np.ndarray):
    """Exact matches of rows (sensor, lh, axis, centre): index pairs."""
    def pack(k):
        return ((k[:, 0] * 4 + k[:, 1]) * 2 + k[:, 2]) * (1 << 33) + k[:, 3]
    rp, dp = pack(ref_keys), pack(dec_keys)
    order = np.argsort(dp, kind="stable")
    pos = np.searchsorted(dp[order], rp)
    pos = np.minimum(pos, len(dp) - 1) if len(dp) else pos
    ok = (len(dp) > 0) & (dp[order][pos] == rp) if len(dp) else np.zeros(len(rp), bool)
    ri = np.nonzero(ok)[0]
    return ri, order[pos[ok]]


def _ootx_out(dec: Decoder, n_stations: int) -> dict:
    out = {}
    for s, info in dec.ootx.items():
        lh = str(station_to_lh(s, n_stations))
        if info is None:
            out[lh] = None
            continue
        out[lh] = {"id": info["id_hex"],
                   **{k: [float(x) for x in info[k]]
                      for k in ("phase", "tilt", "curve", "gibphase", "gibmag")},
                   "mode": info["mode"], "fw_version": info["fw_version"],
                   "station": s}
    return out


def compare_libsurvive(rec_path, device: str = "HMD", n_stations: int = 2) -> dict:
    """Decode a recording's pulses with the firmware decoder; compare with libsurvive's A
    angles, matched on sensor, lighthouse, axis and the pulse centre (start + length/2, the
    length taken from the C line of that pulse)."""
    rec = read_recording(rec_path, device)
    dec, frames = decode_recording(rec, n_stations)
    ref = rec.angles
    # pulse widths by (sensor, start) to get libsurvive's centres
    p = rec.pulses
    pk = p["channel"].astype(np.int64) * (1 << 32) + p["rise"].astype(np.int64)
    order = np.argsort(pk, kind="stable")
    rk = ref["sensor"].astype(np.int64) * (1 << 32) + ref["timecode"].astype(np.int64)
    pos = np.minimum(np.searchsorted(pk[order], rk), max(len(pk) - 1, 0))
    found = (pk[order][pos] == rk) if len(pk) else np.zeros(len(rk), bool)
    width = np.where(found, p["width"][order][pos], 0).astype(np.int64)
    centre = (ref["timecode"].astype(np.int64) + width // 2) & 0xFFFFFFFF
    ref_keys = np.stack([ref["sensor"], ref["lh"], ref["acode"] & 1, centre], axis=1).astype(np.int64)

    rule = [station_to_lh(s, n_stations) for s in range(n_stations)]
    dec_keys, dec_ang = _decoded_table(frames, rule)
    ri, di = _match(ref_keys, dec_keys)
    diff = np.abs(dec_ang[di] - ref["angle"][ri])
    # data-driven check of the station mapping: the other assignment
    mapping_check = {"rule_matches": int(len(ri))}
    if n_stations == 2:
        k2, _ = _decoded_table(frames, rule[::-1])
        mapping_check["swapped_matches"] = int(len(_match(ref_keys, k2)[0]))
    # decoded angles whose pulse libsurvive assigned to another station/axis: wrong ones
    loose_ref = ref_keys[:, [0, 3]]
    loose_dec = dec_keys[:, [0, 3]]
    lr = loose_ref[:, 0] * (1 << 33) + loose_ref[:, 1]
    ld = loose_dec[:, 0] * (1 << 33) + loose_dec[:, 1]
    same_pulse = np.isin(ld, lr)
    matched_dec = np.zeros(len(dec_keys), bool)
    matched_dec[di] = True
    n_conflict = int(np.sum(same_pulse & ~matched_dec))
    n_ref = int(len(ref))
    return {
        "device": device,
        "n_channels": rec.n_channels,
        "n_pulses": int(len(p)),
        "n_reference": n_ref,
        "n_decoded": int(len(dec_keys)),
        "n_matched": int(len(ri)),
        "n_reference_unmatched": n_ref - int(len(ri)),
        "n_decoded_extra": int(len(dec_keys) - len(di)),
        "n_decoded_conflicting": n_conflict,
        "matched_fraction": float(len(ri) / n_ref) if n_ref else float("nan"),
        "max_abs_diff_rad": float(diff.max()) if len(diff) else float("nan"),
        "median_abs_diff_rad": float(np.median(diff)) if len(diff) else float("nan"),
        "n_frames": len(frames),
        "station_to_lh": {str(s): rule[s] for s in range(n_stations)},
        "mapping_check": mapping_check,
        "stats": dec.stats,
        "ootx": _ootx_out(dec, n_stations),
    }


def format_comparison(r: dict) -> str:
    """The comparison as a few lines for the terminal."""
    lines = [f"{r['device']}: {r['n_pulses']} pulses on {r['n_channels']} channels; "
             f"libsurvive angles {r['n_reference']}, ours {r['n_decoded']}",
             f"matched_fraction {r['matched_fraction']:.4f} ({r['n_matched']} matched, "
             f"{r['n_reference_unmatched']} of libsurvive's missing, {r['n_decoded_conflicting']} "
             f"conflicting, {r['n_decoded_extra']} extra before libsurvive's lock)",
             f"|difference| median {r['median_abs_diff_rad']:.3g} rad, max {r['max_abs_diff_rad']:.3g} rad"]
    for lh, o in sorted(r["ootx"].items()):
        if o is None:
            lines.append(f"station lh{lh}: no OOTX frame decoded")
            continue
        cal = ", ".join(f"{k} [{o[k][0]:+.6f}, {o[k][1]:+.6f}]"
                        for k in ("phase", "tilt", "curve", "gibphase", "gibmag"))
        lines.append(f"station lh{lh}: id {o['id']}, {cal}")
    return "\n".join(lines)

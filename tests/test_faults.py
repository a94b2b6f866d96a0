"""Faults the firmware decoder survives: the twin injects each one (twin.Faults, or the test
edits the record stream), the C decoder (lighthouse.firmware) decodes, and the twin's truth
judges.  In every case:
  * no wrong angle: every emitted angle maps back (channel, t_hit = the record's centre
    rise + width // 2) to exactly one record, whose truth is a sweep of the frame's
    station and rotor, and the angle is within a few sigma of the true geometry;
  * every pulse is counted: pulses_in = the sum of the partition counters;
  * lock comes back within the bound DECODER.md states (measured here from the truth).
The figures are in docs/faults.md.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import twin
from lighthouse.config import load_scene
from twin import faults as F
from lighthouse.geometry import ROTOR_PERIOD_S, SLOT_S

fw = pytest.importorskip("lighthouse.firmware")

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "jig.toml"
REC = ROOT.parent / "shared" / "data" / "libsurvive-lh1" / "hmd.rec.gz"
K_SWEEP = twin.KINDS.index("sweep")
K_SYNC = twin.KINDS.index("sync")
TICK_RAD = 2 * np.pi / ROTOR_PERIOD_S / twin.board().tick_hz
PARTITION = fw.STATS_PARTITION      # every pulse ends in exactly one (DECODER.md, "Counters")


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


def sim(scene, seconds=4.0, seed=1, **faults):
    return twin.simulate(scene, seconds, seed=seed, jig_pose="a", faults=twin.Faults(**faults))


def decode(res, pulses=None, counter_bits=None, n_stations=None):
    dec = fw.Decoder(tick_hz=res.tick_hz, counter_bits=counter_bits or res.counter_bits,
                     n_channels=res.rig_true.n_channels,
                     n_stations=n_stations or len(res.stations_true))
    frames = dec.feed(res.pulses if pulses is None else pulses) + dec.flush()
    return dec, frames


def assert_all_counted(dec, n_records):
    s = dec.stats
    assert s["pulses_in"] == n_records
    assert s["pulses_in"] == sum(s[k] for k in PARTITION), s


def expected_by_channel(res):
    exp = twin.expected_angles(res.stations_true, res.rig_true, res.node_truth.positions[0],
                               res.node_truth.quats[0])            # (S, P, 2)
    ch = np.concatenate([n.channels for n in res.rig_true.nodes])
    out = np.full((res.rig_true.n_channels, exp.shape[0], 2), np.nan)
    out[ch] = exp.transpose(1, 0, 2)
    return out


def angle_truth(res, frames, pulses=None, truth=None, counter_bits=None):
    """Per emitted angle: (frame, channel, station, rotor, angle, index of its record)."""
    pulses = res.pulses if pulses is None else pulses
    truth = res.pulse_truth if truth is None else truth
    mod = 1 << (counter_bits or res.counter_bits)
    centre = (pulses["rise"].astype(np.int64) + pulses["width"] // 2) % mod
    where: dict[tuple[int, int], list[int]] = {}
    for i, key in enumerate(zip(pulses["channel"].tolist(), centre.tolist())):
        where.setdefault(key, []).append(i)
    f, ch, s, a = np.nonzero(frames.valid)
    t_hit = frames.t_hit[f, ch, s, a].astype(np.int64)
    rec = np.array([(where.get((int(c), int(t)), [-1, -1]) + [-1])[0]
                    if len(where.get((int(c), int(t)), [])) == 1 else -1
                    for c, t in zip(ch, t_hit)], dtype=np.int64)
    return f, ch, s, a, frames.angle[f, ch, s, a], rec, truth


def assert_no_wrong_angle(res, frames, tol=None, **kw):
    """Every angle is a sweep of its station and rotor at its true angle; returns the
    number of angles and the largest error (rad)."""
    f, ch, s, a, ang, rec, truth = angle_truth(res, frames, **kw)
    assert np.all(rec >= 0), "an angle whose t_hit is the centre of no single record"
    tr = truth[rec]
    if tol is None:   # noise on: a few sigma of the sweep timing noise, plus two ticks
        tol = 6 * SIGMA + 2 * TICK_RAD
    err = np.abs(ang - expected_by_channel(res)[ch, s, a])
    # A noise pulse overlapping a sync copy makes one longer copy (F_MERGED) that rises
    # early by up to the noise width: that slot's flash time, so its angles, move by as
    # much (the decoder cannot tell; the flash is real).  Allow that shift there.
    pulses = res.pulses if kw.get("pulses") is None else kw["pulses"]
    w_s = pulses["width"] / res.tick_hz
    merged_sync = ((truth["fault"] & F.F_MERGED) != 0) & (w_s > 40e-6) & (w_s < 146e-6)
    shifted = np.isin(slot_of(tr["t_true"]), slot_of(truth["t_rise"][merged_sync] + 150e-6))
    lim = tol + np.where(shifted, twin.Faults().noise_width_s[1] * 2 * np.pi / ROTOR_PERIOD_S, 0)
    assert np.all(err < lim), f"max |error| {err.max():.2e} rad > {tol:.2e}"
    sweep = (tr["kind"] == K_SWEEP) & (tr["station"] == s) & (tr["rotor"] == a)
    # A noise pulse overlapping a sweep on one line is one record with the earlier
    # member's truth (twin.pulses: F_MERGED); it still carries the sweep (the error
    # check above holds), so it is a right angle.
    merged = (tr["fault"] & F.F_MERGED) != 0
    assert np.all(sweep | merged), f"angles from kinds {set(tr['kind'][~sweep].tolist())}"
    return len(ang), float(err.max()) if len(err) else 0.0


SIGMA = load_scene(SCENE).noise.sweep_angle_sigma_rad


def slot_of(t):
    return np.floor(np.asarray(t) / SLOT_S + 1e-9).astype(np.int64)


def test_clean_reference(scene):
    """The jig without faults: the yardstick for the others (every sweep after the first
    two slots becomes an angle)."""
    res = sim(scene)
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n >= sweeps - 2 * 3 and dec.stats["locks"] == 1 and dec.stats["lock_losses"] == 0


def test_timer_wrap(scene):
    """The 32-bit counter wraps 1.5 s into the run; and the same records on a 24-bit
    counter (wrapping every 0.2 s at 84 MHz)."""
    res = sim(scene, counter_start=(1 << 32) - int(1.5 * twin.board().tick_hz))
    assert res.pulses["rise"].min() < 1_000_000 < (1 << 32) - 1_000_000 < res.pulses["rise"].max()
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n >= sweeps - 2 * 3 and dec.stats["lock_losses"] == 0

    p24 = res.pulses.copy()
    p24["rise"] &= (1 << 24) - 1
    dec, frames24 = decode(res, p24, counter_bits=24)
    n24, _ = assert_no_wrong_angle(res, frames24, pulses=p24, counter_bits=24)
    assert_all_counted(dec, len(p24))
    assert n24 == n and dec.stats["lock_losses"] == 0


def first_visible_slot(truth, t1, stations):
    """First slot starting after t1 in which every one of `stations` flashes."""
    sy = truth[(truth["kind"] == K_SYNC) & (truth["t_true"] > t1)]
    firsts = [slot_of(sy["t_true"][sy["station"] == s]).min() for s in stations]
    return int(max(firsts))


def test_both_stations_blocked_then_back(scene):
    """Receiver covered for 2.5 s: lock is lost (after 24 blind slots, 200 ms) and comes back
    with angles from the 2nd slot in which both stations are visible again."""
    t0, t1 = 1.0, 3.5
    res = sim(scene, 5.0, blocked=[(0, t0, t1), (1, t0, t1)])
    dec, frames = decode(res)
    assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    assert dec.stats["lock_losses"] == 1 and dec.stats["locks"] == 2
    f, ch, s, a, ang, rec, truth = angle_truth(res, frames)
    slots = slot_of(truth["t_true"][rec])
    g0 = first_visible_slot(truth, t1, (0, 1))
    g1 = int(slots[slots > slot_of(t1)].min())
    assert g1 - g0 == 1            # the bound: the first visible slot only locks
    # and from then on every slot gives its angles (3 photodiodes)
    after = slots[slots >= g1]
    assert len(after) >= 3 * (slot_of(5.0) - g1 - 1)


def test_one_station_blocked_then_back(scene):
    """Station 1 hidden for 2.5 s: the decoder stays locked on station 0 (its angles keep
    coming), station 1's angles stop and resume in its first sweep slot with a flash seen."""
    t0, t1 = 1.0, 3.5
    res = sim(scene, 5.0, blocked=[(1, t0, t1)])
    dec, frames = decode(res)
    assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    assert dec.stats["lock_losses"] == 0 and dec.stats["locks"] == 1
    f, ch, s, a, ang, rec, truth = angle_truth(res, frames)
    slots = slot_of(truth["t_true"][rec])
    blind = (slots > slot_of(t0)) & (slots <= slot_of(t1))
    # station 0 sweeps 60 slots a second, 3 photodiodes: all of its angles keep coming
    assert np.all(s[blind] == 0) and np.count_nonzero(blind) >= 0.98 * 3 * 60 * (t1 - t0)
    sw = truth[(truth["kind"] == K_SWEEP) & (truth["station"] == 1) & (truth["t_true"] > t1)]
    sy = truth[(truth["kind"] == K_SYNC) & (truth["station"] == 1) & (truth["t_true"] > t1)]
    g_back = int(np.intersect1d(slot_of(sw["t_true"]), slot_of(sy["t_true"])).min())
    assert int(slots[(s == 1) & (slots > slot_of(t1))].min()) == g_back   # bound: 0 slots


def test_only_one_station_present(scene):
    """Only station 0 switched on in a two-station system: a lone station's pattern does not
    say which station it is, so the decoder never locks and emits nothing."""
    res = sim(scene, 3.0, stations_present=[0])
    dec, frames = decode(res)
    assert len(frames) == 0 and dec.stats["locks"] == 0
    assert_all_counted(dec, len(res.pulses))
    assert dec.stats["sweeps_unlocked"] == np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)


def test_mode_a_single_station(tmp_path):
    """V1 mode A: one station sweeping every slot (a scene of the jig with station A only),
    decoded with n_stations = 1: angles from the 3rd slot on."""
    st = (ROOT / "scenes" / "stations" / "jig_2stations.toml").read_text()
    first, second = st.split("[[stations]]")[1:3]
    (tmp_path / "one.toml").write_text("[[stations]]" + first)
    doc = SCENE.read_text()
    doc = doc.replace('mjcf = "jig.xml"', f'mjcf = "{ROOT / "scenes" / "jig.xml"}"')
    doc = doc.replace('rig = "rigs/hardware_stack.toml"',
                      f'rig = "{ROOT / "scenes" / "rigs" / "hardware_stack.toml"}"')
    doc = doc.replace('stations = "stations/jig_2stations.toml"', 'stations = "one.toml"')
    (tmp_path / "modea.toml").write_text(doc)
    sc = load_scene(tmp_path / "modea.toml")
    assert len(sc.stations) == 1
    res = sim(sc, 3.0)
    dec, frames = decode(res, n_stations=1)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    f, ch, s, a, ang, rec, truth = angle_truth(res, frames)
    slots = slot_of(truth["t_true"][rec])
    first_slot = int(slot_of(truth["t_true"][truth["kind"] == K_SYNC]).min())
    assert int(slots.min()) - first_slot == 2        # the bound: lock on the 3rd flash
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n >= sweeps - 2 * 3 and set(a.tolist()) == {0, 1}


@pytest.mark.parametrize("factor", [0.3, 0.6, 1.0, 1.5])
def test_reflections(scene, factor):
    """A second, later sweep pulse on the same channel in the same slot (half of all sweeps):
    a similar or wider one drops the slot's angle on that channel, a clearly narrower one
    loses to the direct pulse.  A reflection never becomes an angle."""
    res = sim(scene, reflection_p=0.5, reflection_width_factor=factor)
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    n_refl = res.fault_log["reflections"]
    # every reflection of a locked slot is counted ambiguous (as loser or with its pair)
    assert dec.stats["sweeps_ambiguous"] >= n_refl - dec.stats["sweeps_unlocked"]
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    if factor < 0.6:
        assert n >= sweeps - 2 * 3                    # the direct pulse always wins
    elif factor < 1.0:
        assert sweeps - n_refl - 2 * 3 <= n <= sweeps  # at the 3/5 edge: either
    else:
        assert n <= sweeps - 0.9 * n_refl             # similar or wider: angle dropped


def test_noise_and_ambient(scene):
    """Short noise pulses (0.02-2 us, 2 kHz per channel) and long ambient pulses (0.2-2 ms,
    20 Hz per channel) on every photodiode."""
    res = sim(scene, noise_rate_hz=2000.0, ambient_rate_hz=20.0)
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    assert dec.stats["noise"] > 0.5 * res.fault_log["noise"] and dec.stats["ambient"] > 0
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n > 0.9 * sweeps


def test_partial_sync(scene):
    """Each sync copy lost with probability 0.5: a flash seen by only some photodiodes (or
    none) still places; a missing sweeping flash is extrapolated (flagged) or the slot's
    angles are dropped."""
    res = sim(scene, sync_drop_p=0.5)
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n > 0.8 * sweeps and dec.stats["lock_losses"] == 0


@pytest.mark.parametrize("window", [3, 8])
def test_out_of_order(scene, window):
    """Records moved up to `window` places across channels (a host link)."""
    res = sim(scene, shuffle_window=window)
    assert res.fault_log["reordered"] > 0
    dec, frames = decode(res)
    n, _ = assert_no_wrong_angle(res, frames)
    assert_all_counted(dec, len(res.pulses))
    sweeps = np.count_nonzero(res.pulse_truth["kind"] == K_SWEEP)
    assert n > (0.95 if window <= 3 else 0.8) * sweeps


def drop_bursts(res, n_bursts, lo, hi, seed):
    return F.lost_bursts(len(res.pulses), n_bursts, lo, hi, np.random.default_rng(seed))


def test_ring_overflow(scene):
    """40 bursts of 5-60 consecutive records lost in 4 s: the decoder needs no loss count
    (it never sees ring_overflows) to stay correct."""
    res = sim(scene)
    keep = drop_bursts(res, 40, 5, 60, seed=3)
    p, tr = res.pulses[keep], res.pulse_truth[keep]
    dec, frames = decode(res, p)
    n, _ = assert_no_wrong_angle(res, frames, pulses=p, truth=tr)
    assert_all_counted(dec, len(p))
    sweeps = np.count_nonzero(tr["kind"] == K_SWEEP)
    assert n > 0.6 * sweeps


def test_every_fault_at_once(scene):
    res = sim(scene, 6.0, counter_start=(1 << 32) - 84_000_000, blocked=[(1, 2.0, 3.0)],
              reflection_p=0.1, noise_rate_hz=500.0, ambient_rate_hz=5.0, sync_drop_p=0.2,
              shuffle_window=3)
    keep = drop_bursts(res, 20, 5, 40, seed=4)
    p, tr = res.pulses[keep], res.pulse_truth[keep]
    dec, frames = decode(res, p)
    n, _ = assert_no_wrong_angle(res, frames, pulses=p, truth=tr)
    assert_all_counted(dec, len(p))
    assert n > 0.5 * np.count_nonzero(tr["kind"] == K_SWEEP)


@pytest.mark.skipif(not REC.is_file(), reason="real capture not present")
def test_real_capture_noise():
    """The real recording's own noise pulses and shuffled USB reports: every angle
    libsurvive found, none that it gave another station or axis, every pulse counted."""
    from lighthouse.libsurvive import compare_libsurvive, read_recording
    r = compare_libsurvive(REC)
    assert r["matched_fraction"] == 1.0 and r["n_decoded_conflicting"] == 0
    rec = read_recording(REC)
    dec = fw.Decoder(tick_hz=48_000_000, counter_bits=32, n_channels=rec.n_channels)
    dec.feed(rec.pulses)
    dec.flush()
    assert_all_counted(dec, len(rec.pulses))
    assert dec.stats["noise"] > 0 and dec.stats["late"] == 0

"""twin.Faults: each knob does what it says, and is logged in the pulse truth."""
from pathlib import Path

import numpy as np
import pytest

import twin
from lighthouse.config import load_scene
from lighthouse.geometry import FLASH_SPACING_S, SLOT_S
from twin import faults as F
from twin.pulses import K_AMBIENT, K_NOISE, K_REFLECTION, K_SWEEP, K_SYNC

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "jig.toml"
TICK_HZ = twin.board().tick_hz


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


def run(scene, seconds=0.5, **kw):
    return twin.simulate(scene, seconds, seed=11, ideal=True, faults=twin.Faults(**kw))


def test_all_off_by_default(scene):
    f = twin.Faults()
    assert f.counter_start == 0 and not f.blocked and f.stations_present is None
    assert f.reflection_p == f.noise_rate_hz == f.ambient_rate_hz == f.sync_drop_p == 0
    assert f.shuffle_window == 0
    res = twin.simulate(scene, 0.2, seed=1)
    assert not res.pulse_truth["fault"].any() and not any(res.fault_log.values())


def test_blocked_station(scene):
    res = run(scene, 0.6, blocked=[(1, 0.2, 0.4)])
    tr = res.pulse_truth
    b = tr["station"] == 1
    inside = (tr["t_true"] >= 0.2) & (tr["t_true"] <= 0.4)
    assert not (b & inside).any()
    assert (b & (tr["t_true"] < 0.2)).any() and (b & (tr["t_true"] > 0.4)).any()
    assert ((tr["station"] == 0) & inside & (tr["kind"] == K_SWEEP)).any()


def test_only_some_stations_present(scene):
    res = run(scene, 0.3, stations_present=[1])
    tr = res.pulse_truth
    assert set(tr["station"]) == {1}
    sy = tr["kind"] == K_SYNC
    # B keeps its place in the slot pattern: its flash 417 us after the slot start
    off = tr["t_true"][sy] - np.floor(tr["t_true"][sy] / SLOT_S) * SLOT_S
    assert np.allclose(off, FLASH_SPACING_S)
    assert (tr["kind"] == K_SWEEP).any()


def test_reflections(scene):
    res = run(scene, 0.3, reflection_p=1.0, reflection_delay_s=(30e-6, 60e-6),
              reflection_width_factor=0.5)
    tr, p = res.pulse_truth, res.pulses
    sw, rf = tr["kind"] == K_SWEEP, tr["kind"] == K_REFLECTION
    assert rf.sum() == sw.sum() == res.fault_log["reflections"]
    assert np.all(tr["fault"][rf] & F.F_REFLECTION)
    # each reflection: same channel and slot as a direct pulse, later by the delay
    direct = {(int(c), int(round(t * 1e9))): i for i, (c, t) in
              enumerate(zip(tr["channel"][sw], tr["t_true"][sw]))}
    rise_sw, rise_rf = p["rise"][sw].astype(np.int64), p["rise"][rf].astype(np.int64)
    for j, (c, t) in enumerate(zip(tr["channel"][rf], tr["t_true"][rf])):
        i = direct[(int(c), int(round(t * 1e9)))]
        ws, wr = int(p["width"][sw][i]), int(p["width"][rf][j])
        lag = (rise_rf[j] + wr / 2) - (rise_sw[i] + ws / 2)
        assert 30e-6 * TICK_HZ - 2 <= lag <= 60e-6 * TICK_HZ + 2
        assert abs(wr - 0.5 * ws) <= 2
        assert np.floor(t / SLOT_S) == np.floor((t + lag / TICK_HZ) / SLOT_S)


def test_noise_pulses(scene):
    res = run(scene, 1.0, noise_rate_hz=500.0)
    tr = res.pulse_truth
    nz = tr["kind"] == K_NOISE
    expected = 500.0 * 1.0 * 3
    assert abs(nz.sum() - expected) < 5 * np.sqrt(expected)
    assert res.fault_log["noise"] >= nz.sum()                    # a few may merge with others
    w = res.pulses["width"][nz & ~(tr["fault"] & F.F_MERGED).astype(bool)]
    assert w.max() <= 2e-6 * TICK_HZ + 1 and w.min() >= 0
    assert np.all(tr["fault"][nz] & F.F_INJECTED)


def test_ambient_pulses_saturate(scene):
    res = run(scene, 2.0, ambient_rate_hz=20.0)
    tr, p = res.pulse_truth, res.pulses
    am = tr["kind"] == K_AMBIENT
    assert am.sum() > 20
    w_true = tr["fall_ticks"][am] - tr["rise_ticks"][am]
    assert w_true.min() >= 200e-6 * TICK_HZ - 1
    sat = w_true > 0xFFFF
    assert sat.any() and (~sat).any()
    assert np.all(p["width"][am][sat] == 0xFFFF)
    assert np.all(p["flags"][am][sat] == 0x01) and np.all(p["flags"][am][~sat] == 0)
    assert np.all(tr["fault"][am][sat] & F.F_SATURATED)
    # an ambient pulse over a sync or sweep becomes one record on that channel
    assert res.fault_log["merged"] > 0


def test_sync_seen_by_only_some_photodiodes(scene):
    full = run(scene, 0.5)
    res = run(scene, 0.5, sync_drop_p=0.5)
    n_full = (full.pulse_truth["kind"] == K_SYNC).sum()
    tr = res.pulse_truth
    n = (tr["kind"] == K_SYNC).sum()
    assert n + res.fault_log["sync_copies_dropped"] == n_full
    assert abs(n / n_full - 0.5) < 0.08
    assert res.fault_log["partial_flashes"] > 0
    assert (tr["fault"] & F.F_PARTIAL_SYNC).any()
    assert ((tr["kind"] == K_SWEEP).sum() == (full.pulse_truth["kind"] == K_SWEEP).sum())


def test_out_of_order_records(scene):
    ref = run(scene, 0.5)
    res = run(scene, 0.5, shuffle_window=4)
    tr, p = res.pulse_truth, res.pulses
    fall = tr["fall_ticks"]
    assert np.any(np.diff(fall) < 0)                              # not in falling-edge order
    assert res.fault_log["reordered"] > 0 and (tr["fault"] & F.F_REORDERED).any()
    # the same records, each channel's own in order, none moved more than the window
    assert np.array_equal(np.sort(ref.pulse_truth["fall_ticks"]), np.sort(fall))
    for c in np.unique(p["channel"]):
        m = p["channel"] == c
        assert np.all(np.diff(fall[m]) >= 0)
    order = np.argsort(fall, kind="stable")
    assert np.abs(order - np.arange(len(order))).max() <= 4


def test_bounded_shuffle_unit():
    rng = np.random.default_rng(0)
    ch = rng.integers(0, 5, 2000)
    perm = F.bounded_shuffle(ch, 6, rng)
    assert np.array_equal(np.sort(perm), np.arange(2000))
    assert np.abs(perm - np.arange(2000)).max() <= 6
    for c in range(5):
        assert np.all(np.diff(perm[ch[perm] == c]) > 0)

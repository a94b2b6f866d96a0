"""twin.simulate: timing against the analytic angle model, optics, occlusion, record order,
counter wrap, ground truth and error sources."""
import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import twin
from lighthouse.config import Noise, load_scene
from lighthouse.geometry import (FLASH_SPACING_S, ROTOR_PERIOD_S, SLOT_S, StationPose,
                             euler_to_rotation, ideal_angles, look_at_rotation,
                             quat_wxyz_to_rotation, rotation_to_quat_wxyz)
from twin.board import PULSE_DTYPE
from twin.pulses import K_SWEEP, K_SYNC

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "scenes" / "jig.toml"
TICK_HZ = twin.board().tick_hz
OMEGA = 2 * np.pi / ROTOR_PERIOD_S


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


def unwrapped(res):
    """Rise and fall ticks of the records since t = 0 (t0_ticks), unwrapped from the capture
    counter (the run is shorter than half a wrap; a jittered edge may fall just before 0)."""
    mod = 1 << res.counter_bits
    rise = (res.pulses["rise"].astype(np.int64) - res.counter_start + mod // 2) % mod - mod // 2
    return rise, rise + res.pulses["width"]


def pd_world(res, t_index=0):
    out = []
    for i, nd in enumerate(res.rig_true.nodes):
        R = quat_wxyz_to_rotation(res.node_truth.quats[t_index, i]).as_matrix()
        out.append(res.node_truth.positions[t_index, i] + nd.positions @ R.T)
    return np.concatenate(out)


def test_record_dtype_and_kinds(scene):
    res = twin.simulate(scene, 0.2, ideal=True)
    assert res.pulses.dtype == PULSE_DTYPE and res.pulses.dtype.itemsize == 8
    assert len(res.pulse_truth) == len(res.pulses)
    assert np.array_equal(res.pulse_truth["channel"], res.pulses["channel"])
    assert set(res.kinds()) == {"sync", "sweep"}
    assert (res.tick_hz, res.counter_bits) == (84_000_000, 32)


def test_ideal_sweep_centres_match_the_analytic_angles_within_one_tick(scene):
    """Bound: the capture latches floor(t * f) at both edges, so the record's centre
    (rise + width / 2) lies in (t_true - 1 tick, t_true]; we assert |error| < 1 tick."""
    for pose in scene.jig.poses:
        res = twin.simulate(scene, 0.25, ideal=True, jig_pose=pose)
        tr = res.pulse_truth
        rise, fall = unwrapped(res)
        sw = tr["kind"] == K_SWEEP
        assert sw.sum() == 3 * 30                                  # every slot, every pd
        pts = pd_world(res)
        st = {s.index: s for s in res.stations_believed}           # ideal: believed == true
        flat = np.cumsum([0] + [len(n.photodiodes) for n in res.rig_true.nodes])
        pd = flat[tr["node"][sw]] + tr["photodiode"][sw]
        ang = np.array([ideal_angles(st[s].pose.to_station(pts[p]))[r]
                        for s, r, p in zip(tr["station"][sw], tr["rotor"][sw], pd)])
        slot = np.floor(tr["t_true"][sw] / SLOT_S)
        t_flash = slot * SLOT_S + tr["station"][sw] * FLASH_SPACING_S
        t_expected = t_flash + (ang + np.pi / 2) / OMEGA
        centre = (rise[sw] + fall[sw]) / 2 / TICK_HZ
        err = centre - t_expected
        assert np.abs(err).max() < 1.0 / TICK_HZ
        # and the angle from the records' own flash (earliest sync rise of that station)
        sy = tr["kind"] == K_SYNC
        flash_rise = {}
        for g, s, r0 in zip(np.floor(tr["t_true"][sy] / SLOT_S + 1e-9).astype(int),
                            tr["station"][sy], rise[sy]):
            flash_rise[(g, s)] = min(flash_rise.get((g, s), r0), r0)
        fr = np.array([flash_rise[(int(g), int(s))] for g, s in zip(slot, tr["station"][sw])])
        a_rec = ((rise[sw] + fall[sw]) / 2 - fr) / TICK_HZ * OMEGA - np.pi / 2
        assert np.abs(a_rec - ang).max() < OMEGA / TICK_HZ      # one tick of angle, 4.5 urad


def test_calibration_moves_the_sweeps_as_the_station_model_says(scene):
    sc = dataclasses.replace(scene, noise=dataclasses.replace(Noise.ideal(), calibration=True))
    res = twin.simulate(sc, 0.1)
    exp = twin.expected_angles(res.stations_true, res.rig_true, res.node_truth.positions[0],
                               res.node_truth.quats[0])        # measured angles, calibrated
    assert not res.stations_true[0].calibration.is_zero()
    tr = res.pulse_truth
    rise, fall = unwrapped(res)
    sw = tr["kind"] == K_SWEEP
    slot = np.floor(tr["t_true"][sw] / SLOT_S)
    t_flash = slot * SLOT_S + tr["station"][sw] * FLASH_SPACING_S
    a = ((rise[sw] + fall[sw]) / 2 / TICK_HZ - t_flash) * OMEGA - np.pi / 2
    want = exp[tr["station"][sw], tr["photodiode"][sw], tr["rotor"][sw]]
    assert np.abs(a - want).max() < OMEGA / TICK_HZ
    # the calibration shifts (tens of milliradians) are far above the one-tick bound
    pts = pd_world(res)
    st = {s.index: s for s in res.stations_true}
    raw = np.array([ideal_angles(st[s].pose.to_station(pts[p]))[r]
                    for s, r, p in zip(tr["station"][sw], tr["rotor"][sw], tr["photodiode"][sw])])
    assert np.abs(a - raw).min() > 1e-3


def test_sync_widths_fall_in_the_decoders_bins(scene):
    res = twin.simulate(scene, 0.5, seed=4)                      # with delays and jitter
    tr = res.pulse_truth
    sy = tr["kind"] == K_SYNC
    len48 = res.pulses["width"][sy] * 48e6 / TICK_HZ
    c = tr["code"][sy].astype(int)
    assert set(np.unique(c)) >= {0, 1, 4, 5}                    # axis and skip both ways
    assert np.all(len48 >= 2500 + 500 * c) and np.all(len48 < 3000 + 500 * c)
    # copies of one flash end together (within jitter), start up to sync_delay_max_s late
    rise, fall = unwrapped(res)
    key = np.round(tr["t_true"][sy] * 1e7).astype(np.int64) * 8 + tr["station"][sy]
    for k in np.unique(key)[:50]:
        m = key == k
        jitter = 6 * scene.noise.sync_jitter_s * TICK_HZ + 2
        assert np.ptp(fall[sy][m]) <= jitter
        assert np.ptp(rise[sy][m]) <= scene.optics.sync_delay_max_s * TICK_HZ + jitter


def test_both_stations_flash_every_slot_417us_apart(scene):
    res = twin.simulate(scene, 0.1, ideal=True)
    tr = res.pulse_truth
    sy = tr["kind"] == K_SYNC
    t = np.unique(np.round(tr["t_true"][sy], 9))
    d = np.diff(t)
    assert np.allclose(d[0::2], FLASH_SPACING_S) and np.allclose(d[1::2], SLOT_S - FLASH_SPACING_S)


def _scene_with_stations(scene, n):
    """The jig scene with n stations (copies of A and B, moved around the jig)."""
    out, base = [], scene.stations
    spots = [(-1.2, -1.5, 2.6), (1.8, -1.5, 2.6), (1.8, 2.2, 2.6), (-1.2, 2.2, 2.6)]
    for i in range(n):
        s = copy.deepcopy(base[i % 2])
        pos = np.array(spots[i])
        s.name, s.index = f"S{i}", i
        s.pose = StationPose(pos, look_at_rotation(pos, [0.3, 0.35, 0.8]))
        out.append(s)
    return dataclasses.replace(scene, stations=out)


@pytest.mark.parametrize("n", [1, 3, 4])
def test_one_to_four_stations(scene, n):
    res = twin.simulate(_scene_with_stations(scene, n), 4 * n * SLOT_S, ideal=True)
    tr = res.pulse_truth
    sw, sy = tr["kind"] == K_SWEEP, tr["kind"] == K_SYNC
    g = np.floor(tr["t_true"] / SLOT_S + 1e-9).astype(int)
    k = g % (2 * n)
    assert np.array_equal(tr["station"][sw], k[sw] // 2)
    assert np.array_equal(tr["rotor"][sw], k[sw] % 2)
    assert set(tr["station"][sy]) == set(range(n))
    skip = (tr["code"][sy] >> 2) & 1
    if n == 1:
        assert not skip.any()
    else:
        assert np.array_equal(skip == 0, tr["station"][sy] == k[sy] // 2)


def test_field_of_view_gates_the_sweeps(scene):
    sc = copy.deepcopy(scene)
    sc.stations[1].fov_phase_deg = (120.0, 156.0)               # B's lasers on late only
    res = twin.simulate(sc, 0.2, ideal=True)
    tr = res.pulse_truth
    sw = tr["kind"] == K_SWEEP
    phase = np.degrees((tr["t_true"] - np.floor(tr["t_true"] / SLOT_S) * SLOT_S
                        - tr["station"] * FLASH_SPACING_S) * OMEGA)
    assert (tr["station"][sw] == 0).any()
    b = sw & (tr["station"] == 1)
    assert np.all((phase[b] >= 120) & (phase[b] <= 156))
    full = twin.simulate(scene, 0.2, ideal=True).pulse_truth
    assert b.sum() < ((full["kind"] == K_SWEEP) & (full["station"] == 1)).sum()


def test_acceptance_cone(scene):
    # pose a: the board faces up; station A is 49.8 deg off its normal, B 53.1 deg
    res = twin.simulate(scene, 0.1, ideal=True, jig_pose="a")
    pts = pd_world(res)
    inc = {s.index: np.degrees(np.arccos((s.pose.position - pts)[:, 2]
                                         / np.linalg.norm(s.pose.position - pts, axis=1)))
           for s in res.stations_true}
    assert inc[0].max() < 51.0 < inc[1].min()
    sc = dataclasses.replace(scene, optics=dataclasses.replace(scene.optics,
                                                               acceptance_half_angle_deg=51.0))
    tr = twin.simulate(sc, 0.1, ideal=True, jig_pose="a").pulse_truth
    assert set(tr["station"]) == {0}                             # B outside every cone
    assert ((tr["kind"] == K_SWEEP) & (tr["station"] == 0)).any()
    sc.optics.acceptance_half_angle_deg = 10.0
    assert len(twin.simulate(sc, 0.1, ideal=True).pulses) == 0


def _scene_with_box(scene, tmp_path, centre, group):
    xml = (ROOT / "scenes" / "jig.xml").read_text()
    box = (f'<geom name="blocker" type="box" size="0.08 0.08 0.08" pos="{centre[0]} {centre[1]} '
           f'{centre[2]}" group="{group}"/>\n  </worldbody>')
    (tmp_path / "jig_blocked.xml").write_text(xml.replace("</worldbody>", box))
    toml = SCENE.read_text().replace('mjcf = "jig.xml"', f'mjcf = "{tmp_path}/jig_blocked.xml"')
    toml = toml.replace('rig = "', f'rig = "{ROOT}/scenes/').replace(
        'stations = "', f'stations = "{ROOT}/scenes/')
    (tmp_path / "scene.toml").write_text(toml)
    return load_scene(tmp_path / "scene.toml")


def test_occlusion_by_a_geom_between_station_and_node(scene, tmp_path):
    node = scene.jig.pose_xyz(scene.jig.poses["a"])
    a = scene.stations[0].pose.position
    mid = a + 0.5 * (node - a)
    blocked = _scene_with_box(scene, tmp_path, mid, group=1)
    tr = twin.simulate(blocked, 0.2, ideal=True, jig_pose="a").pulse_truth
    assert len(tr) and set(tr["station"]) == {1}                 # all of A's pulses gone
    assert ((tr["kind"] == K_SWEEP) & (tr["station"] == 1)).sum() == 3 * 12
    # the same box in a visual-only group (3) occludes nothing
    visual = _scene_with_box(scene, tmp_path, mid, group=3)
    full = twin.simulate(visual, 0.2, ideal=True, jig_pose="a").pulse_truth
    assert set(full["station"]) == {0, 1}
    # the node's own board does not occlude its photodiodes (exclude nothing else)
    assert len(full) == len(twin.simulate(scene, 0.2, ideal=True, jig_pose="a").pulses)


def test_records_are_in_falling_edge_order(scene):
    res = twin.simulate(scene, 0.3, seed=2)
    rise, fall = unwrapped(res)
    assert np.all(np.diff(fall) >= 0)
    # syncs: weak copies start late but end with the others, so rise order differs
    assert np.any(np.diff(rise) < 0)
    tie = np.diff(fall) == 0
    assert np.all(np.diff(res.pulses["channel"].astype(int))[tie] > 0)


def test_counter_wrap(scene):
    ref = twin.simulate(scene, 0.3, seed=5)
    r0 = ref.pulses["rise"].astype(np.int64)
    k = int(np.argmax(r0 > 0.1 * TICK_HZ))                        # a sync copy ~0.1 s in
    start = (1 << 32) - int(r0[k]) - 100                          # it rises 100 ticks before
    res = twin.simulate(scene, 0.3, seed=5, faults=twin.Faults(counter_start=start))
    assert res.t0_ticks == start
    r = res.pulses["rise"].astype(np.int64)
    assert r[k] == (1 << 32) - 100 and r[k] + res.pulses["width"][k] > 1 << 32  # straddles
    later = r0 > r0[k] + 200
    assert later.sum() > 10 and r[later].max() < TICK_HZ        # everything later wrapped
    assert np.array_equal((r - start) % (1 << 32), ref.pulses["rise"])
    for f in ("width", "channel", "flags"):
        assert np.array_equal(res.pulses[f], ref.pulses[f])      # widths across the wrap too


def test_node_truth_and_believed_vs_true(scene):
    res = twin.simulate(scene, 0.1, seed=7, jig_pose="b")
    nt = res.node_truth
    assert nt.positions.shape == (1, 1, 3) and nt.quats.shape == (1, 1, 4) and nt.names == ["node"]
    jig = scene.jig
    nominal = jig.pose_xyz(jig.poses["b"])
    d = np.linalg.norm(nt.positions[0, 0] - nominal)
    assert 0 < d < 6 * scene.noise.jig_position_sigma_m * np.sqrt(3)
    # ideal: the true pose is the nominal one
    ideal = twin.simulate(scene, 0.1, ideal=True, jig_pose="b").node_truth
    np.testing.assert_allclose(ideal.positions[0, 0], nominal, atol=1e-12)
    q = rotation_to_quat_wxyz(euler_to_rotation(0.0, 0.0, np.radians(45.0)))
    np.testing.assert_allclose(ideal.quats[0, 0], q, atol=1e-9)
    # stations: believed = surveyed; true differ by about the configured sigma
    for b, t, s in zip(res.stations_believed, res.stations_true, scene.stations):
        np.testing.assert_array_equal(b.pose.position, s.pose.position)
        e = np.linalg.norm(t.pose.position - b.pose.position)
        assert 0 < e < 6 * scene.noise.station_position_sigma_m * np.sqrt(3)
        ang = np.degrees((t.pose.rotation.inv() * b.pose.rotation).magnitude())
        assert 0 < ang < 6 * scene.noise.station_orientation_sigma_deg * np.sqrt(3)
    pb = res.rig_believed.nodes[0].positions
    pt = res.rig_true.nodes[0].positions
    assert 0 < np.abs(pt - pb).max() < 6 * scene.noise.photodiode_position_sigma_m
    # believed rig: the design, declaring the placement tolerance the twin applied
    for nb, ns in zip(res.rig_believed.nodes, scene.rig.nodes):
        np.testing.assert_array_equal(nb.positions, ns.positions)
        assert nb.photodiode_position_sigma_m == scene.noise.photodiode_position_sigma_m
    for b in res.stations_believed:
        assert b.position_sigma_m == scene.noise.station_position_sigma_m
        assert b.orientation_sigma_deg == scene.noise.station_orientation_sigma_deg
    # calibration off: true stations (and their OOTX) carry none
    sc = dataclasses.replace(scene, noise=dataclasses.replace(scene.noise, calibration=False))
    off = twin.simulate(sc, 0.05)
    assert all(s.calibration.is_zero() for s in off.stations_true + off.stations_believed)
    # seeded: the same seed gives the same run, another seed another one
    again = twin.simulate(scene, 0.1, seed=7, jig_pose="b")
    assert np.array_equal(again.pulses, res.pulses)
    other = twin.simulate(scene, 0.1, seed=8, jig_pose="b")
    assert not np.array_equal(other.node_truth.positions, res.node_truth.positions)


def test_angle_noise_has_the_configured_sigma(scene):
    sig = 2e-4
    sc = dataclasses.replace(scene, noise=dataclasses.replace(Noise.ideal(),
                                                              sweep_angle_sigma_rad=sig))
    res = twin.simulate(sc, 2.0, seed=1)
    tr = res.pulse_truth
    rise, fall = unwrapped(res)
    sw = tr["kind"] == K_SWEEP
    err = ((rise[sw] + fall[sw]) / 2 / TICK_HZ - tr["t_true"][sw]) * OMEGA
    assert abs(err.std() / sig - 1) < 0.1 and abs(err.mean()) < 3 * sig / np.sqrt(sw.sum()) + 1e-5


def test_start_time_offsets_the_run(scene):
    res = twin.simulate(scene, 0.1, ideal=True, start_time_s=100.0)
    tr = res.pulse_truth
    assert tr["t_true"].min() >= 100.0 and tr["t_true"].max() < 100.1 + SLOT_S
    first = int(res.pulses["rise"][0])                           # 100 s is past one wrap
    assert first == int(np.floor(100.0 * TICK_HZ)) % (1 << 32)

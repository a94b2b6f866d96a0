"""The per-sweep EKF (estimator/tracking.py) on synthetic angles from the model itself."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from estimator import MeasurementModel  # noqa: E402
from estimator.rotations import exp_so3, log_so3  # noqa: E402
from estimator.tracking import (AngleStream, TrackerConfig, synthetic_stream,  # noqa: E402
                                track_node)
from estimator.uncertainty import crlb  # noqa: E402
from lighthouse import config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SIGMA = 65e-6
CHI2_6_997 = 20.06          # chi-square 6 dof, 99.73 % ("3 sigma")


@pytest.fixture(scope="module")
def model():
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    stations = config.load_stations(ROOT / "scenes" / "stations" / "room_2stations.toml")
    return MeasurementModel(rig.node("chest"), stations)


R0 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # board z -> world +x
P0 = np.array([0.11, 0.0, 1.25])
V = np.array([0.3, -0.2, 0.05])
W = np.radians([0.0, 10.0, 20.0])


def pose_at(t):
    return P0 + V * t, exp_so3(W * t) @ R0


def err(res, k, t):
    p, R = pose_at(t)
    r_est = res.rotations()[k].as_matrix()
    return np.concatenate([res.position[k] - p, log_so3(r_est @ R.T)])


CFG = TrackerConfig(accel_psd=0.01, angular_accel_psd=0.01)


def run(model, t1=3.0, blind=None, seed=1, cfg=CFG, edit=None):
    s = synthetic_stream(model, pose_at, 0.0, t1, SIGMA, np.random.default_rng(seed), blind)
    if edit is not None:
        edit(s)
    grid = np.arange(0.0, t1, 1 / 30) + 1 / 60
    return s, grid, track_node(model, s, grid, cfg)


def test_converges_to_truth_at_crlb_scale(model):
    _, grid, res = run(model, 2.0)
    assert res.stats["rejected"] == 0 and res.events[0]["event"] == "initialised"
    late = np.flatnonzero(grid > 1.0)
    assert np.all(res.status[late] == "tracking")
    p, R = pose_at(grid[late[-1]])
    one_cycle = crlb(model, p, R, SIGMA)           # what one 12-angle cycle gives
    nees = []
    for k in late:
        e = err(res, k, grid[k])
        nees.append(e @ np.linalg.solve(res.pose_covariance[k], e))
        assert np.linalg.norm(e[:3]) < 2e-3 and np.linalg.norm(e[3:]) < np.radians(3)  # 0.95 mm
    # consistent (chi2(6) mean 6; the filter is somewhat conservative), never far out
    assert 1.0 < np.mean(nees) < 9.0 and max(nees) < 3 * CHI2_6_997
    # the filter's uncertainty is at the CRLB scale (it fuses many cycles, but predicts to
    # sample times between sweeps): within a factor of a few of one cycle's bound
    tr_f = np.trace(res.pose_covariance[late[-1]][:3, :3])
    assert tr_f < 12 * np.trace(one_cycle[:3, :3])     # measured 6.3


def test_blind_interval_covariance_grows_error_within_3_sigma_and_relocks(model):
    s, grid, res = run(model, 3.0, blind=[(1.0, 1.6)])
    blind = np.flatnonzero((grid > 1.0) & (grid < 1.6))
    sig = [np.trace(res.pose_covariance[k][:3, :3]) for k in blind]
    assert np.all(np.diff(sig) > 0), "covariance grows while blind"
    assert sig[-1] > 20 * sig[0]
    assert set(res.status[blind[3:]]) == {"coasting"}
    for k in blind:
        e = err(res, k, grid[k])
        assert e @ np.linalg.solve(res.pose_covariance[k], e) < CHI2_6_997
    after = np.flatnonzero(grid > 1.8)
    assert np.all(res.status[after] == "tracking")
    assert max(np.linalg.norm(err(res, k, grid[k])[:3]) for k in after) < 3e-3
    assert res.stats["reinitialisations"] == 0      # short blind: re-locked by updates


def test_long_blind_interval_is_lost_then_reinitialised_from_map(model):
    cfg = TrackerConfig(accel_psd=5.0, angular_accel_psd=50.0)
    _, grid, res = run(model, 3.0, blind=[(0.8, 2.0)], cfg=cfg)
    assert "lost" in set(res.status[(grid > 1.2) & (grid < 2.0)])
    assert res.stats["reinitialisations"] == 1
    ev = res.events[-1]
    assert ev["event"] == "reinitialised" and 2.0 < ev["t_s"] < 2.1
    k = np.flatnonzero(grid > 2.4)
    assert set(res.status[k]) == {"tracking"}
    assert max(np.linalg.norm(err(res, i, grid[i])[:3]) for i in k) < 5e-3


def test_gating_rejects_and_counts_a_wrong_angle(model):
    def inject(s: AngleStream):
        i = int(np.searchsorted(s.t, 1.5))
        s.angle[i] += 0.01                              # 150 sigma off
    _, grid, res = run(model, 2.0, edit=inject)
    _, _, clean = run(model, 2.0)
    assert res.stats["rejected"] == 1 and clean.stats["rejected"] == 0
    assert res.stats["accepted"] == clean.stats["accepted"] - 1
    k = np.flatnonzero(grid > 1.5)
    d = np.abs(res.position[k] - clean.position[k]).max()
    assert d < 2e-4, "the wrong angle did not move the track"


def test_uninitialised_until_determinable(model):
    # the first 0.3 s only station 0 rotor 0 (3 angles per cycle): no MAP start yet
    def drop(s: AngleStream):
        keep = ~((s.t < 0.3) & ((s.st != 0) | (s.rotor != 0)))
        for f in ("t", "cycle", "pd", "st", "rotor", "angle"):
            setattr(s, f, getattr(s, f)[keep])
    _, grid, res = run(model, 1.0, edit=drop)
    assert np.all(res.status[grid < 0.3] == "uninitialised")
    assert res.events[0]["event"] == "initialised" and res.events[0]["t_s"] >= 0.3
    assert res.status[-1] == "tracking"


# ---------------------------------------------------------------- the compiled filter
@pytest.mark.parametrize("station_file", ["room_2stations.toml", "room_4stations.toml"])
def test_one_row_model_equals_the_full_model(station_file):
    from estimator.sweep_row import RowConstants, predict_row
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    stations = config.load_stations(ROOT / "scenes" / "stations" / station_file)
    rng = np.random.default_rng(3)
    for calibrated in (True, False):
        mdl = MeasurementModel(rig.node("thigh_r"), stations, calibrated=calibrated)
        if calibrated:      # non-zero calibration on every field, so that each term is tested
            for s in mdl.stations:
                for f in ("phase", "tilt", "curve", "gibphase", "gibmag"):
                    setattr(s.calibration, f, rng.normal(0, 0.01, 2))
            mdl = MeasurementModel(rig.node("thigh_r"), stations)
        rc = RowConstants.of(mdl)
        for _ in range(5):
            p = P0 + rng.normal(0, 0.3, 3)
            R = exp_so3(rng.normal(0, 0.4, 3)) @ R0
            c, j = mdl.predict_with_jacobian(p, R)
            for i in range(mdl.n_pd):
                for s in range(mdl.n_st):
                    for r in (0, 1):
                        f, H = predict_row(rc, p, R, i, s, r)
                        assert abs(f - c[i, s, r]) < 1e-13
                        np.testing.assert_allclose(H, j[i, s, r], rtol=1e-10, atol=1e-12)


def _reference_at_sweep_ends(model, s, cfg):
    """tracking.track_node (the reference, full-model updates) sampled just after each
    sweep's last angle."""
    from estimator.sweep_filter import sweeps_of
    _, start = sweeps_of(s)
    ends = np.r_[start[1:] - 1, len(s) - 1]
    return track_node(model, s, s.t[ends] + 1e-9, cfg)


def _assert_run_equals_reference(run, ref, min_fraction):
    """The compiled filter's run equals the reference's track (positions, velocities, pose
    covariance, events) on the sweeps both hold, at least min_fraction of those it holds
    (returned as a mask).
    The sweeps of a (re)initialising cycle hold the MAP start at the cycle's mean time (the
    reference predicts it on to the sample time): compared from the next cycle on."""
    has = (~np.isnan(run.x[:, 0]) & ~run.map_init
           & np.isin(ref.status, ["tracking", "coasting"]))
    assert has.sum() > min_fraction * (~np.isnan(run.x[:, 0])).sum()
    np.testing.assert_allclose(run.x[has, :3], ref.position[has], atol=1e-7)
    np.testing.assert_allclose(run.x[has, 3:6], ref.velocity[has], atol=1e-5)
    np.testing.assert_allclose(run.P[has][:, :6, :6], ref.pose_covariance[has],
                               rtol=1e-5, atol=1e-10)   # the 1e-9 s sampling offset
    assert [e["event"] for e in run.events] == [e["event"] for e in ref.events]
    return has


@pytest.mark.parametrize("blind,stations", [(None, 2), ([(0.8, 2.0)], 2), (None, 4)])
def test_compiled_filter_equals_the_reference(model, blind, stations):
    from estimator.sweep_filter import filter_stream
    if stations == 4:       # two more stations in front of the board (4 slots per cycle more)
        from dataclasses import replace as _r
        from lighthouse.geometry import StationPose
        two = model.stations
        more = [_r(s, name=s.name + "2", index=s.index + 2,
                   pose=StationPose(s.pose.position + [0.0, 0.4, 0.3], s.pose.rotation))
                for s in two]
        model = MeasurementModel(model.node, two + more)
    cfg = TrackerConfig(accel_psd=5.0, angular_accel_psd=50.0)
    s = synthetic_stream(model, pose_at, 0.0, 2.6, SIGMA, np.random.default_rng(4), blind)
    s.angle[int(np.searchsorted(s.t, 0.5))] += 0.01          # one gated out
    ref = _reference_at_sweep_ends(model, s, cfg)
    run = filter_stream(model, s, cfg)
    _assert_run_equals_reference(run, ref, 0.8)
    assert int((run.accepted == 1).sum()) == ref.stats["accepted"]
    assert int((run.accepted == 0).sum()) == ref.stats["rejected"]



def _surveyed_and_true(model, pd_sigma=0.0, seed=7, declared=((0.01, 0.5), (0.01, 0.5))):
    """The model's stations declaring a survey (declared: (position_sigma_m,
    orientation_sigma_deg) per station; default 1 cm / 0.5 deg) and the rig pd_sigma, and a
    model of the true stations: each moved by a 1 cm / 0.5 deg draw."""
    from dataclasses import replace as _r
    from lighthouse.geometry import StationPose
    rng = np.random.default_rng(seed)
    surveyed = [_r(s, position_sigma_m=d[0], orientation_sigma_deg=d[1])
                for s, d in zip(model.stations, declared)]
    true = [_r(s, pose=StationPose(s.pose.position + rng.normal(0, 0.01, 3),
                                   exp_so3(rng.normal(0, np.radians(0.5), 3)) @ s.pose.matrix))
            for s in model.stations]
    node = _r(model.node, photodiode_position_sigma_m=pd_sigma)
    return MeasurementModel(node, surveyed), MeasurementModel(model.node, true)


@pytest.mark.parametrize("pd_errors,declared", [
    ("white", ((0.01, 0.5), (0.01, 0.5))), ("states", ((0.01, 0.5), (0.01, 0.5))),
    ("white", ((0.0, 0.5), (0.0, 0.0)))])     # one station, its orientation only: no gauge
def test_compiled_filter_equals_the_reference_with_station_error_states(model, pd_errors,
                                                                         declared):
    """Angles from biased stations, the filter told the surveyed ones and their declared
    errors (estimator/tracking.py FilterErrors): 12 + 6 per declaring station (+ 3 per
    photodiode) states, a reinitialisation after a blind interval."""
    from estimator.sweep_filter import filter_stream
    filt, true = _surveyed_and_true(model, pd_sigma=2e-4, declared=declared)
    cfg = TrackerConfig(accel_psd=5.0, angular_accel_psd=50.0, photodiode_errors=pd_errors)
    s = synthetic_stream(true, pose_at, 0.0, 2.6, SIGMA, np.random.default_rng(4),
                         [(0.8, 2.0)])
    ref = _reference_at_sweep_ends(filt, s, cfg)
    run = filter_stream(filt, s, cfg)
    n_e = (6 * sum(max(d) > 0 for d in declared)
           + (3 * filt.n_pd if pd_errors == "states" else 0))
    assert run.final[2].shape == (12 + n_e, 12 + n_e)
    has = _assert_run_equals_reference(run, ref, 0.6)
    assert "reinitialised" in [e["event"] for e in run.events]
    assert int((run.accepted == 1).sum()) == ref.stats["accepted"]
    # the pose given the error states is the filter's own part: below the pose's
    own = run.P_own[has]
    assert np.all(np.linalg.eigvalsh(run.P[has][:, :6, :6] - own) > -1e-12)


def test_station_error_states_absorb_the_survey_errors(model):
    """Without the states the biased stations' angles are gated out by the hundred; with
    them none is, the innovations are white at the angle noise again (the noise estimated
    from them near the true 65 urad), the station errors' estimate is within 3 sd of the
    truth and the pose error within chi2(6) 99.9 % of its covariance."""
    from dataclasses import replace as _r
    from lighthouse.rotations import log_so3
    from estimator.sweep_filter import filter_stream
    from estimator.track import estimate_angle_noise
    filt, true = _surveyed_and_true(model)
    s = synthetic_stream(true, pose_at, 0.0, 3.0, SIGMA, np.random.default_rng(5))
    cfg = TrackerConfig(accel_psd=0.1, angular_accel_psd=1.0)
    bare = filter_stream(filt, s, _r(cfg, error_states=False))
    run = filter_stream(filt, s, cfg)
    assert (bare.accepted == 0).sum() > 100 and (run.accepted == 0).sum() == 0
    sigma, _, _ = estimate_angle_noise(filt, s, cfg)
    assert 0.8 * SIGMA < sigma < 1.25 * SIGMA, sigma
    x, R, P, _, _, eb, Rb, _ = run.final
    p, R_true = pose_at(run.t[-1])
    e = np.concatenate([x[:3] - p, log_so3(R @ R_true.T)])
    assert e @ np.linalg.solve(P[:6, :6], e) < 22.46            # chi2(6) 99.9 %
    sd = np.sqrt(np.diag(P)[12:]).reshape(2, 6)
    for k, (st_f, st_t) in enumerate(zip(filt.stations, true.stations)):
        d = np.r_[st_t.pose.position - st_f.pose.position - eb[k],
                  log_so3(st_t.pose.matrix @ (Rb[k] @ st_f.pose.matrix).T)]
        assert np.all(np.abs(d) < 3 * sd[k]), (d, sd[k])


@pytest.mark.parametrize("blind,update_when_lost", [(None, False), ([(0.8, 2.0)], False),
                                                    ([(0.8, 2.0)], True)])
def test_a_run_continued_from_its_first_cycles_equals_the_whole_run(model, blind,
                                                                    update_when_lost):
    from dataclasses import replace as _r
    from estimator.sweep_filter import _prefix_length, filter_stream
    cfg = TrackerConfig(accel_psd=5.0, angular_accel_psd=50.0, update_when_lost=update_when_lost)
    s = synthetic_stream(model, pose_at, 0.0, 2.6, SIGMA, np.random.default_rng(4), blind)
    whole = filter_stream(model, s, cfg)
    for t_cut in (0.5, 1.2, 2.3):            # before, in and after the blind interval
        k = int(np.searchsorted(s.cycle, s.cycle[np.searchsorted(s.t, t_cut)]))
        head = AngleStream(s.node, s.t[:k], s.cycle[:k], s.pd[:k], s.st[:k], s.rotor[:k],
                           s.angle[:k])
        head_run = filter_stream(model, head, cfg)
        assert _prefix_length(head_run, model, cfg, s) == k       # it is continued from
        cont = filter_stream(model, s, cfg, prefix=head_run)
        for f in ("d2", "nu", "hph", "accepted", "x", "R", "P", "t", "last_update_t",
                  "init_t", "map_init", "why"):
            np.testing.assert_array_equal(getattr(cont, f), getattr(whole, f), err_msg=f)
        assert cont.events == whole.events
    if blind:
        assert any(e["event"] == "reinitialised" for e in whole.events)
    # a prefix that is not this run's beginning is not used: another config, other angles
    other = _r(cfg, sigma_rad=2 * cfg.sigma_rad)
    np.testing.assert_array_equal(filter_stream(model, s, other, prefix=head_run).nu,
                                  filter_stream(model, s, other).nu)
    s2 = AngleStream(s.node, s.t, s.cycle, s.pd, s.st, s.rotor, s.angle + 1e-5)
    np.testing.assert_array_equal(filter_stream(model, s2, cfg, prefix=head_run).nu,
                                  filter_stream(model, s2, cfg).nu)



def test_the_sigma_shortcuts_decide_as_the_eigenvalues():
    """The kernel's lost test and sweep_status's sigmas skip the eigenvalues where the
    diagonal and the trace settle the comparison: the same decisions, near the limit too."""
    from estimator.sweep_filter import _max_sigma_beyond
    from estimator.track import _max_sigma
    rng = np.random.default_rng(7)
    A = rng.normal(size=(400, 3, 3)) * rng.uniform(0.2, 3.0, (400, 1, 1))
    C = A @ np.swapaxes(A, 1, 2) * 1e-4                  # PSD, sigmas around 10 to 50 mm
    exact = np.sqrt(np.linalg.eigvalsh(C).max(axis=1))
    for limit in (0.005, 0.02, 0.05, float(np.median(exact))):
        P = np.zeros((12, 12))
        for c, e in zip(C, exact):
            P[:3, :3] = c
            assert _max_sigma_beyond(P, 0, limit) == (e > limit)
        got = _max_sigma(C, limit)
        assert np.array_equal(got > limit, exact > limit)
        shown = got >= limit                             # exact where not settled below
        np.testing.assert_array_equal(got[shown], _max_sigma(C)[shown])


# ---------------------------------------------------------------- lhtwin track
@pytest.fixture(scope="module")
def chest_only():
    rig = config.load_rig(ROOT / "scenes" / "rigs" / "humanoid_5nodes.toml")
    return (config.Rig([rig.node("chest")]),
            config.load_stations(ROOT / "scenes" / "stations" / "room_2stations.toml"))


def _table(rig, stations, sigma, t1=2.4, seed=1):
    # (the synthetic angles are the model's, seen or not: from 2.5 s on the turning board
    # faces away from station A, a pose track's plausibility test rejects)
    from estimator.tracking import stream_table
    node = rig.node("chest")
    s = synthetic_stream(MeasurementModel(node, stations), pose_at, 0.0, t1, sigma,
                         np.random.default_rng(seed))
    return stream_table(s, node, stations)


@pytest.mark.parametrize("sigma", [65e-6, 3e-4])
def test_track_estimates_the_angle_noise_and_is_ok_when_consistent(chest_only, sigma):
    from estimator.track import track_angles
    rig, stations = chest_only
    out = track_angles(_table(rig, stations, sigma), rig, stations)
    assert out.sigma_source.startswith("estimated")
    # measured: 63.5 urad for 65, 259 urad for 300
    assert 0.8 * sigma < out.sigma_rad["chest"] < 1.2 * sigma
    p = out.poses
    ok = p.status == "ok"
    assert ok.mean() > 0.9 and np.all(np.diff(p.t_s) >= 0)
    e = np.array([np.linalg.norm(p.position[i] - pose_at(p.t_s[i])[0]) for i in np.flatnonzero(ok)])
    assert np.median(e) < 4e-3 * sigma / 65e-6 and e.max() < 12e-3 * sigma / 65e-6
    not_ok = set(s.split(":")[0] for s in p.status[~ok])
    assert not_ok <= {"initialising", "converging"}, not_ok


def test_track_with_an_understated_noise_is_not_ok(chest_only):
    from estimator.track import track_angles
    rig, stations = chest_only
    out = track_angles(_table(rig, stations, 3e-4, t1=2.0), rig, stations, sigma_rad=3e-5)
    assert not (out.poses.status == "ok").any()
    assert any(s.startswith("inconsistent: ") for s in out.poses.status)


def test_track_command_writes_sweep_rate_poses(chest_only, tmp_path, capsys):
    import json
    from lhtwin.cli import main
    from lighthouse.config import stations_to_dict
    from lighthouse.formats import POSE_COLUMNS, read_poses, write_angles
    rig, stations = chest_only
    table = _table(rig, stations, 65e-6, t1=1.5)
    path = tmp_path / "run.angles.csv"
    write_angles(path, table)
    (tmp_path / "run.angles.meta.json").write_text(json.dumps(
        {"rig": rig.to_dict(), **stations_to_dict(stations)}))
    argv = ["track", str(path), "-o", str(tmp_path / "p.csv")]
    assert main(argv) == 0
    header = (tmp_path / "p.csv").read_text().splitlines()[0].split(",")
    assert header[:len(POSE_COLUMNS)] == POSE_COLUMNS and header[-1] == "t_sweep_s"
    poses = read_poses(tmp_path / "p.csv")
    assert len(poses) == 180                         # 1.5 s x 120 sweeps per second
    assert (poses.status == "ok").sum() > 150
    ok = poses.status == "ok"
    assert np.all(np.isfinite(poses.rms_residual_rad[ok])) and np.all(poses.cov[ok, 0, 0] > 0)
    # a filtered pose holds for its sweep's last angle; an initialising cycle's sweeps report
    # the MAP start at the cycle's mean angle time
    assert np.all(np.abs(poses.t_sweep[ok] - poses.t_s[ok]) < 1 / 120)
    assert np.all(np.abs(poses.t_sweep - poses.t_s) < 1 / 30)
    meta = json.loads((tmp_path / "p.meta.json").read_text())
    assert meta["tracker"]["angle_noise_source"].startswith("estimated")
    # bad input: one line, exit 2
    table.station[3] = "nowhere"
    write_angles(path, table)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "unknown station" in err and str(path) in err and len(err.strip().splitlines()) == 1


def test_compile_kernels_runs_the_filter():
    from estimator.sweep_filter import compile_kernels
    compile_kernels()          # raises if the warm-up stream was not filtered


def test_on_the_real_headset_the_filter_sits_on_the_frame_by_frame_map(real_headset):
    """The real HTC headset (libsurvive recording, the firmware decoder's angles): the filter
    (`lhtwin track`, noise estimated) within 1 mm / 0.5 deg (median) of the frame-by-frame MAP
    (`lhtwin estimate`), its ok sweep poses interpolated to the MAP's ok times."""
    from estimator.nodes import estimate_nodes
    from estimator.track import track_angles
    from evaluation.score import truth_at
    from lighthouse.geometry import quat_wxyz_to_rotation
    rig, stations, groups, _, table = real_headset
    flt = track_angles(table, rig, stations).poses
    fbf = estimate_nodes(groups, rig, stations)
    ok = flt.status == "ok"
    assert ok.mean() > 0.95                         # measured: 1841 of 1871
    f_t = flt.t_s[ok]
    m = (fbf.status == "ok") & (fbf.t_s >= f_t.min()) & (fbf.t_s <= f_t.max())
    assert m.sum() > 400                            # measured: 460 cycles
    p, r = truth_at((f_t, flt.position[ok], flt.quat_wxyz[ok]), fbf.t_s[m])
    dp = np.linalg.norm(p - fbf.position[m], axis=1)
    da = np.degrees((r * quat_wxyz_to_rotation(fbf.quat_wxyz[m]).inv()).magnitude())
    # measured: 0.225 mm / 0.072 deg median (p90 1.45 mm / 0.74 deg)
    print(f"{m.sum()} cycles: median {np.median(dp) * 1e3:.3f} mm / {np.median(da):.3f} deg")
    assert np.median(dp) < 1e-3 and np.median(da) < 0.5

"""Never confidently wrong: the six setup mistakes give no ok pose; the batched path equals the
reference; stream and alone agree; jumps, the prior and degenerate rigs are named; the fused
model is finite near the rotor axes."""
import csv
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from lhtwin.cli import main as lhtwin  # noqa: E402
from lighthouse import config  # noqa: E402
from lighthouse.formats import read_poses  # noqa: E402
from estimator import Measurement, MeasurementModel, Prior, estimate  # noqa: E402
from estimator.api import DEFAULT_PRIOR  # noqa: E402
from estimator.batch import estimate_batch, flag_jumps  # noqa: E402
from estimator.consistency import DeclaredErrors  # noqa: E402

SCENE = ROOT / "scenes" / "humanoid_2stations.toml"


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("mistakes")
    assert lhtwin(["simulate", str(SCENE), "--motion", "gait_in_place", "--seconds", "4",
                   "-o", str(d / "s.lhc")]) == 0
    assert lhtwin(["decode", str(d / "s.lhc"), "-o", str(d / "s.angles.csv")]) == 0
    return d


def _statuses(capture, angles, *extra, refused=None, command="estimate"):
    """The statuses of the poses `lhtwin estimate` (or `track`) writes; Counter({"refused":
    1}) where the input is refused at the door (exit 2; allowed only when `refused` names the
    mistake)."""
    out = capture / "out.poses.csv"
    out.unlink(missing_ok=True)
    rc = lhtwin([command, str(angles), "-o", str(out), *extra])
    if refused and rc == 2:
        return Counter({"refused": 1, "ok": 0})
    assert rc == 0
    return Counter(r["status"].split(":")[0] for r in csv.DictReader(out.open()))


def _angles_variant(capture, name, edit):
    """A copy of the angle file edited row by row, with the sidecar (noise, OOTX) beside it."""
    rows = list(csv.DictReader((capture / "s.angles.csv").open()))
    out = capture / f"{name}.angles.csv"
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow(edit(dict(r)))
    (capture / f"{name}.angles.meta.json").write_text(
        (capture / "s.angles.meta.json").read_text())
    return out


def _meta(capture):
    return json.loads((capture / "s.angles.meta.json").read_text())


def _rig_variant(capture, name, edit_node):
    rig = _meta(capture)["rig"]
    for n in rig["nodes"]:
        edit_node(n)
    path = capture / f"{name}.rig.json"
    path.write_text(json.dumps(rig))
    return path


def test_correct_setup_is_mostly_ok(capture):
    c = _statuses(capture, capture / "s.angles.csv")
    assert c["ok"] > 0.6 * sum(c.values()), c
    assert "inconsistent" not in c, c


def _swap(d, a, b):
    return lambda r: {**r, d: {a: b, b: a}.get(r[d], r[d])}


@pytest.mark.parametrize("mistake", ["station labels swapped", "rotor labels swapped",
                                     "angles in degrees"])
def test_angle_file_mistakes_give_no_ok_pose(capture, mistake):
    edit = {"station labels swapped": _swap("station", "A", "B"),
            "rotor labels swapped": _swap("rotor", "0", "1"),
            "angles in degrees": lambda r: {**r, "angle_rad":
                                            "%.9e" % np.degrees(float(r["angle_rad"]))}}[mistake]
    # angles in degrees leave the field of view (|angle| > pi/2): the reader refuses them
    c = _statuses(capture, _angles_variant(capture, mistake.replace(" ", "_"), edit),
                  refused=mistake == "angles in degrees")
    assert c["ok"] == 0, c


def _mm(n):
    for p in n["photodiodes"]:
        p["position"] = [v * 1000.0 for v in p["position"]]


def _two_channels_swapped(n):
    a, b = n["photodiodes"][0], n["photodiodes"][1]
    a["channel"], b["channel"] = b["channel"], a["channel"]
    a["name"], b["name"] = b["name"], a["name"]


def _one_point(n):
    for p in n["photodiodes"]:
        p["position"] = [0.0, 0.0, 0.0]


@pytest.mark.parametrize("mistake,edit", [("rig in millimetres", _mm),
                                          ("photodiode channels permuted", _two_channels_swapped),
                                          ("all photodiodes at one point", _one_point)])
def test_rig_file_mistakes_give_no_ok_pose(capture, mistake, edit):
    rig = _rig_variant(capture, mistake.replace(" ", "_"), edit)
    # a rig in millimetres or with its photodiodes at one point breaks the rig file's limits
    # (lighthouse/limits.py): the loader refuses it; the estimator is tested on it below
    c = _statuses(capture, capture / "s.angles.csv", "--rig", str(rig),
                  refused=mistake != "photodiode channels permuted")
    assert c["ok"] == 0, c


_ANGLE_EDITS = {"station labels swapped": _swap("station", "A", "B"),
                "rotor labels swapped": _swap("rotor", "0", "1"),
                "angles in degrees": lambda r: {**r, "angle_rad":
                                                "%.9e" % np.degrees(float(r["angle_rad"]))}}


@pytest.mark.parametrize("mistake", ["station labels swapped", "rotor labels swapped",
                                     "angles in degrees", "rig in millimetres",
                                     "photodiode channels permuted"])
def test_track_on_the_setup_mistakes_gives_no_ok_pose(capture, mistake):
    """The per-sweep filter's station and photodiode error states (1 cm / 0.5 deg, 0.2 mm
    declared) cannot absorb a setup mistake (metres, tens of degrees): no ok pose, where the
    correct setup gives many."""
    right = _statuses(capture, capture / "s.angles.csv", command="track")
    assert right["ok"] > 0.2 * sum(right.values()), right
    if mistake in _ANGLE_EDITS:
        angles, extra = _angles_variant(capture, "t_" + mistake.replace(" ", "_"),
                                        _ANGLE_EDITS[mistake]), ()
    else:
        edit = _mm if mistake == "rig in millimetres" else _two_channels_swapped
        angles = capture / "s.angles.csv"
        extra = ("--rig", str(_rig_variant(capture, "t_" + mistake.replace(" ", "_"), edit)))
    c = _statuses(capture, angles, *extra, command="track",
                  refused=mistake in ("angles in degrees", "rig in millimetres"))
    assert c["ok"] == 0, c


def test_a_rig_with_its_photodiodes_at_one_point_is_rank_deficient(capture):
    """Past the loader (a rig built in code): every fitted pose is rank-deficient, none ok."""
    from dataclasses import replace

    from lighthouse import config
    from lighthouse.formats import read_angles
    from lighthouse.pipeline import group_measurements
    from estimator.nodes import estimate_nodes

    meta = _meta(capture)
    rig = config.parse_rig(meta["rig"], "sidecar")
    rig = config.Rig([replace(n, photodiodes=[replace(p, position=np.zeros(3))
                                              for p in n.photodiodes]) for n in rig.nodes])
    stations = config.parse_stations({"stations": meta["stations"]}, "sidecar")
    groups = group_measurements(read_angles(capture / "s.angles.csv"), rig, stations)
    poses = estimate_nodes(groups, rig, stations)
    c = Counter(s.split(":")[0] for s in poses.status)
    assert c["ok"] == 0 and c["rank-deficient"] > 0.5 * len(poses), c


@pytest.fixture(scope="module")
def jig_capture(tmp_path_factory):
    """7 s of the jig: long enough for the decoder to decode each station's OOTX frame (id)."""
    d = tmp_path_factory.mktemp("jig_ids")
    assert lhtwin(["simulate", str(ROOT / "scenes" / "jig.toml"), "--seconds", "7",
                   "-o", str(d / "j.lhc")]) == 0
    assert lhtwin(["decode", str(d / "j.lhc"), "-o", str(d / "j.angles.csv")]) == 0
    assert len(json.loads((d / "j.angles.meta.json").read_text())["ootx"]) == 2
    return d


def _jig_estimate(d, name, edit=None, command="estimate"):
    meta = json.loads((d / "j.angles.meta.json").read_text())
    st = meta["stations"]
    if edit:
        edit(st)
    path = d / f"{name}.stations.json"
    path.write_text(json.dumps({"stations": st}))
    out = d / f"{name}.{command}.poses.csv"
    assert lhtwin([command, str(d / "j.angles.csv"), "-o", str(out),
                   "--stations", str(path)]) == 0
    return read_poses(out)


def _swap_keys(keys):
    def edit(st):
        for k in keys:
            st[0][k], st[1][k] = st[1][k], st[0][k]
    return edit


# the ways a user swaps two entries: the tables' contents under their names, or the names
@pytest.mark.parametrize("how,keys", [
    ("contents", ("index", "position", "quat_wxyz", "calibration", "ootx", "fov_phase_deg")),
    ("names", ("name",))])
def test_stations_swapped_in_the_station_file_gives_no_ok_pose(jig_capture, how, keys):
    right = _jig_estimate(jig_capture, "right")
    assert (right.status == "ok").mean() > 0.9
    poses = _jig_estimate(jig_capture, how, _swap_keys(keys))
    assert (poses.status == "ok").sum() == 0
    # every pose that was fitted at all says why: the decoded id belongs to the other entry
    fitted = np.array([not s.startswith("underdetermined") for s in poses.status])
    said = [s in ("inconsistent: station A's OOTX id 0x0aa54f65 is station B's in the station "
                  "file (stations swapped?)",
                  "inconsistent: station B's OOTX id 0xf77e21f3 is station A's in the station "
                  "file (stations swapped?)") for s in poses.status]
    assert fitted.sum() > 0 and np.all(np.array(said)[fitted]), Counter(poses.status)


def test_track_with_stations_swapped_in_the_station_file_gives_no_ok_pose(jig_capture):
    right = _jig_estimate(jig_capture, "right", command="track")
    assert (right.status == "ok").mean() > 0.5
    poses = _jig_estimate(jig_capture, "contents", _swap_keys(
        ("index", "position", "quat_wxyz", "calibration", "ootx", "fov_phase_deg")),
        command="track")
    assert (poses.status == "ok").sum() == 0
    assert all("stations swapped?" in s for s in poses.status)


def test_station_indices_swapped_bind_by_name(jig_capture):
    # the angles name their station; the decoded ids agree with the names: the same poses
    right = _jig_estimate(jig_capture, "right")
    poses = _jig_estimate(jig_capture, "indices", _swap_keys(("index",)))
    assert (poses.status == right.status).all()
    ok = right.status == "ok"
    assert np.abs(poses.position[ok] - right.position[ok]).max() < 1e-9


def test_a_wrong_id_names_both_ids(jig_capture):
    def edit(st):
        st[1]["ootx"]["id"] = 0x12345678
    poses = _jig_estimate(jig_capture, "wrong_id", edit)
    msg = "inconsistent: station B's OOTX id 0xf77e21f3 is not the station file's 0x12345678"
    rows = list(csv.DictReader((jig_capture / "j.angles.csv").open()))
    uses_b = {(int(r["cycle"]), r["photodiode"].split("/")[0]) for r in rows
              if r["station"] == "B"}
    has_b = np.array([(int(c), n) in uses_b for c, n in zip(poses.cycle, poses.node)])
    assert has_b.any()
    # every pose that used station B's angles says so; the others are untouched
    assert (poses.status[has_b] == msg).all()
    right = _jig_estimate(jig_capture, "right")
    assert (poses.status[~has_b] == right.status[~has_b]).all()


@pytest.mark.xfail(strict=True, reason=(
    "poses alone exchanged between the two stations of room_2stations.toml, ids left with "
    "their indices: the stations are mirror images (y -> -y), so the exchanged world explains "
    "every angle as well as the true one (same rms residual), the decoded ids agree with the "
    "file, and no photodiode faces away (incidence <= 47 deg in the exchanged fits, 63 in the "
    "true ones): nothing in the data contradicts it"))
def test_station_poses_alone_swapped_gives_no_ok_pose(capture):
    st = _meta(capture)["stations"]
    for k in ("position", "quat_wxyz"):
        st[0][k], st[1][k] = st[1][k], st[0][k]
    path = capture / "swapped.stations.json"
    path.write_text(json.dumps({"stations": st}))
    c = _statuses(capture, capture / "s.angles.csv", "--stations", str(path))
    assert c["ok"] == 0, c


def test_poses_file_has_the_rms_residual(capture):
    out = capture / "out.poses.csv"
    assert lhtwin(["estimate", str(capture / "s.angles.csv"), "-o", str(out)]) == 0
    poses = read_poses(out)
    ok = poses.status == "ok"
    assert np.isfinite(poses.rms_residual_rad[ok]).all()
    assert (poses.rms_residual_rad[ok] < 0.05).all()
    # a file written before the column existed still reads
    rows = list(csv.reader(out.open()))
    col = rows[0].index("rms_residual_rad")
    old = capture / "old.poses.csv"
    with old.open("w", newline="") as f:
        csv.writer(f).writerows([r[:col] + r[col + 1:] for r in rows])
    back = read_poses(old)
    assert np.isnan(back.rms_residual_rad).all() and len(back) == len(poses)


def _node_measurements(capture, node):
    from lighthouse.formats import read_angles
    from lighthouse.pipeline import group_measurements
    from estimator.nodes import stations_with_ootx

    meta = _meta(capture)
    rig = config.parse_rig(meta["rig"], "meta")
    stations = config.parse_stations({"stations": meta["stations"]}, "meta")
    stations, _ = stations_with_ootx(stations, {int(k): v for k, v in meta["ootx"].items()})
    g = group_measurements(read_angles(capture / "s.angles.csv"), rig, stations)[node]
    model = MeasurementModel(rig.node(node), stations)
    prior = Prior.upright(cone_deg=rig.node(node).prior_cone_deg, width_deg=5.0)
    return g, model, prior, DeclaredErrors.of(model, meta["angle_noise_sigma_rad"])


@pytest.mark.parametrize("node", ["shank_l", "thigh_r"])
def test_batch_equals_reference_and_stream_equals_alone(capture, node):
    g, model, prior, errors = _node_measurements(capture, node)
    sigma = np.radians(2.5)
    kw = dict(node=node, cycles=g.cycle, times=g.t_s, sigma=sigma, prior=prior, errors=errors)
    alone = estimate_batch(g.angles, model, stream=False, **kw)
    stream = estimate_batch(g.angles, model, stream=True, **kw)
    # the batch against the single-measurement reference (every status; poses where fitted),
    # on the measurements that needed the exploration and a sample of the others
    explored = [i for i, e in enumerate(alone) if e.note != "batched"]
    sample = sorted(set(explored[:25]) | set(range(0, len(alone), 15)))
    for i in sample:
        ref = estimate(Measurement(node, int(g.cycle[i]), float(g.t_s[i]), g.angles[i]), model,
                       sigma=sigma, prior=prior, errors=errors)
        assert ref.status.split(":")[0] == alone[i].status.split(":")[0], (i, ref.status,
                                                                            alone[i].status)
        if ref.ok:
            assert np.linalg.norm(ref.position - alone[i].position) < 1e-4
    # stream and alone: the same pose wherever both are ok
    both = [i for i in range(len(alone)) if alone[i].ok and stream[i].ok]
    assert len(both) > 0.9 * sum(e.ok for e in alone)
    d = np.array([np.linalg.norm(alone[i].position - stream[i].position) for i in both])
    assert d.max() < 1e-3, d.max()


def test_a_jump_is_not_ok(capture):
    g, model, prior, errors = _node_measurements(capture, "chest")
    ests = estimate_batch(g.angles, model, node="chest", cycles=g.cycle, times=g.t_s,
                          prior=prior, errors=errors)
    ok = [i for i, e in enumerate(ests) if e.ok]
    k = ok[len(ok) // 2]
    ests[k].position = ests[k].position + np.array([0.0, 0.0, 1.0])   # 1 m in 33 ms
    assert flag_jumps(ests) == 1
    assert ests[k].status.startswith("jump"), ests[k].status


def test_the_prior_is_named_when_it_rejects():
    from estimator.bench import jig_truth
    from lighthouse.geometry import euler_to_rotation

    model, poses, noise = jig_truth()
    _, p, _ = poses[0]
    R = euler_to_rotation(np.radians(100.0), 0.0, 0.0).as_matrix()    # 100 deg from upright
    e = estimate(Measurement("node", 0, 0.0, model.predict(p, R)), model, prior=DEFAULT_PRIOR)
    assert e.status.startswith("rejected by the prior (upright cone 60 deg)"), e.status
    e = estimate(Measurement("node", 0, 0.0, model.predict(p, R)), model,
                 prior=Prior.upright(cone_deg=180.0))
    assert e.ok, e.status


def test_fused_model_finite_near_each_rotor_axis():
    sc = config.load_scene(SCENE)
    model = MeasurementModel(sc.rig.nodes[0], sc.stations)     # calibrated: tilt != 0
    for s, st in enumerate(sc.stations):
        rs = st.pose.rotation.as_matrix()
        # rotor 0 turns about the station's z axis, rotor 1 about its y axis
        for axis in (rs[:, 2], rs[:, 1]):
            for off_deg in (0.01, 0.05, 0.1):
                for sign in (1.0, -1.0):
                    side = np.cross(axis, rs[:, 0])
                    d = sign * axis + np.radians(off_deg) * side / np.linalg.norm(side)
                    p = st.pose.position + 2.0 * d / np.linalg.norm(d)
                    R = np.eye(3)
                    c, j = model.predict_with_jacobian(p, R)
                    g = model.predict_generic(p, R)
                    assert np.isfinite(c).all() and np.isfinite(j).all()
                    assert np.isfinite(g).all()
                    np.testing.assert_allclose(c, g, atol=1e-9)


def test_no_calibration_declares_what_it_leaves_out(capture):
    # the model without the stations' calibration (up to 0.06 rad of phase) is told so: its
    # fits are not inconsistent, but their orientation is honestly uncertain
    c = _statuses(capture, capture / "s.angles.csv", "--no-calibration")
    assert "inconsistent" not in c, c
    assert c["ok"] < 0.5 * sum(c.values()), c


def test_declared_errors_match_monte_carlo():
    """consistency(): the expected rms residual and the pose covariance are what fits of
    angles drawn with the declared errors really give (stations off by their survey sigma,
    photodiodes off by their placement tolerance, angle noise), at the jig's pose."""
    from estimator.bench import jig_truth
    from estimator.consistency import consistency
    from estimator.lm import BatchObjective, solve_lm_batch
    from estimator.rotations import exp_so3, log_so3
    from lighthouse.geometry import measured_angles

    model, poses, _ = jig_truth()
    _, p_true, r_true = poses[0]
    errors = DeclaredErrors(65e-6, (4e-3,) * model.n_st, (np.radians(0.15),) * model.n_st,
                            2e-4)
    rng = np.random.default_rng(7)
    n = 400
    cal = model.cal
    angles = np.empty((n,) + model.shape)
    for k in range(n):
        pd = model.pd + rng.normal(0.0, errors.photodiode_position_sigma_m, model.pd.shape)
        x = p_true + pd @ r_true.T                                    # (P, 3) world
        for s in range(model.n_st):
            pos = model.st_pos[s] + rng.normal(0.0, errors.station_position_sigma_m[s], 3)
            rot = exp_so3(rng.normal(0.0, errors.station_orientation_sigma_rad[s], 3)) @ \
                model.st_rot[s]
            ps = (x - pos) @ rot
            c = None if cal is None else type(cal)(**{f: np.asarray(getattr(cal, f))[:, s]
                                                     for f in cal.FIELDS})
            angles[k, :, s] = measured_angles(ps, c)
    angles += rng.normal(0.0, errors.angle_sigma_rad, angles.shape)
    bobj = BatchObjective(model, angles, 0.0436, Prior.none())
    p, R, _, _, conv, rms = solve_lm_batch(bobj, np.tile(p_true, (n, 1)),
                                           np.tile(r_true, (n, 1, 1)), with_rms=True)
    assert conv.all()
    err = np.hstack([p - p_true, np.array([log_so3(r @ r_true.T) for r in R])])
    expected, ok, cov = consistency(model, errors, p_true[None], r_true[None],
                                    ~np.isnan(angles[:1]), [0.0])
    ratio_rms = np.sqrt(np.mean(rms ** 2)) / expected[0]
    assert 0.85 < ratio_rms < 1.15, ratio_rms
    sample = np.cov(err.T)
    ratio_sd = np.sqrt(np.diag(sample) / np.diag(cov[0]))
    assert np.all((ratio_sd > 0.8) & (ratio_sd < 1.2)), ratio_sd
    # and the test passes what the declared errors make, so an ok pose is not refused
    _, ok_all, _ = consistency(model, errors, p, R, ~np.isnan(angles), rms)
    assert ok_all.mean() > 0.99


DECKS = ROOT / "scenes" / "rigs" / "humanoid_5decks.toml"


def test_flat_decks_on_a_walking_body_give_no_wrong_ok_pose():
    """Four-photodiode flat decks (the Crazyflie deck's geometry) seen by one station have a
    mirror pose; warm starts on the stream must not pick one silently (before the mirror
    check: 10 of 456 ok poses 95-113 deg off in these 4 s)."""
    from experiments.wrong_poses import check_motion

    r = check_motion("gait_in_place", 4.0, 0, rig=DECKS)
    assert r["ok"] > 300
    assert r["wrong"] == 0, r["nodes"]
    assert r["statuses"].get("ambiguous", 0) > 0


def _deck_one_station():
    """(model, angles, p, R) of a deck tilted 40 deg, seen by the first station alone."""
    from lighthouse.geometry import measured_angles
    from estimator.rotations import exp_so3

    rig = config.load_rig(DECKS)
    sc = config.load_scene(SCENE)
    model = MeasurementModel(rig.node("chest"), sc.stations)
    p = model.st_pos[0] + model.st_rot[0][:, 0] * 2.5
    R = exp_so3(np.radians([40.0, 10.0, 25.0]))
    x = p + model.pd @ R.T
    angles = np.full(model.shape, np.nan)
    c = None if model.cal is None else type(model.cal)(
        **{f: np.asarray(getattr(model.cal, f))[:, 0] for f in model.cal.FIELDS})
    angles[:, 0] = measured_angles((x - model.st_pos[0]) @ model.st_rot[0], c)
    return model, angles, p, R


def test_a_one_station_deck_fit_has_its_mirror_found():
    from estimator.api import SIGMA_PAPER
    from estimator.batch import mirror_ambiguous

    model, angles, p, R = _deck_one_station()
    none = Prior.none()
    assert mirror_ambiguous(model, angles[None], p[None], R[None], [0.0], none, SIGMA_PAPER)[0]
    # the same deck seen by both stations: no mirror
    from lighthouse.geometry import measured_angles
    x = p + model.pd @ R.T
    both = angles.copy()
    c = None if model.cal is None else type(model.cal)(
        **{f: np.asarray(getattr(model.cal, f))[:, 1] for f in model.cal.FIELDS})
    both[:, 1] = measured_angles((x - model.st_pos[1]) @ model.st_rot[1], c)
    assert not mirror_ambiguous(model, both[None], p[None], R[None], [0.0], none,
                                SIGMA_PAPER)[0]
    # the single-measurement path: a warm start at the truth is not taken as the answer
    est = estimate(Measurement("chest", 0, 0.0, angles), model, prior=none,
                   x0=(p, R), errors=DeclaredErrors.of(model))
    assert est.status.startswith("ambiguous"), est.status

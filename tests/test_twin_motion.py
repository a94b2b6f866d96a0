"""twin with a moving body: fan crossings solved for the photodiode's motion in the slot,
and poses sampled once per slot.  The stage takes any object with qpos(model, times)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

import twin
from lighthouse.config import load_rig, load_scene
from lighthouse.geometry import FLASH_SPACING_S, ROTOR_PERIOD_S, SLOT_S, ideal_angles
from twin.pulses import K_SWEEP

ROOT = Path(__file__).resolve().parent.parent
TICK_HZ = twin.board().tick_hz
OMEGA = 2 * np.pi / ROTOR_PERIOD_S
V = np.array([2.0, -1.0, 0.5])        # m/s: fast, so the motion within a slot matters
P0 = np.array([0.1, 0.2, 0.8])

MJCF = """<mujoco>
  <worldbody>
    <body name="node" pos="0 0 0">
      <freejoint/>
      <geom type="box" size="0.03 0.025 0.008" pos="0 0 -0.0085" group="2" mass="0.1"/>
    </body>
  </worldbody>
</mujoco>"""


class Linear:
    """A motion: the node translates at V from P0, board facing up."""

    def qpos(self, model, times):
        t = np.asarray(times, float)
        q = np.zeros((len(t), model.nq))
        q[:, :3] = P0 + t[:, None] * V
        q[:, 3] = 1.0
        return q


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("moving")
    (d / "m.xml").write_text(MJCF)
    (d / "s.toml").write_text(f"""[scene]
mjcf = "m.xml"
rig = "{ROOT}/scenes/rigs/hardware_stack.toml"
stations = "{ROOT}/scenes/stations/jig_2stations.toml"
""")
    return load_scene(d / "s.toml")


def test_moving_sweep_centres_solve_the_crossing(scene):
    res = twin.simulate(scene, 0.2, ideal=True, motion=Linear())
    nt = res.node_truth
    n_slots = 24
    assert nt.positions.shape == (n_slots + 1, 1, 3)          # once per slot boundary
    np.testing.assert_allclose(nt.times, np.arange(n_slots + 1) * SLOT_S)
    np.testing.assert_allclose(nt.positions[:, 0], P0 + nt.times[:, None] * V, atol=1e-12)
    tr, p = res.pulse_truth, res.pulses
    sw = tr["kind"] == K_SWEEP
    assert sw.sum() == 3 * n_slots
    st = {s.index: s for s in res.stations_true}
    pd_local = res.rig_true.nodes[0].positions
    centre = (p["rise"][sw].astype(np.int64) + p["width"][sw] / 2) / TICK_HZ
    worst, shift = 0.0, 0.0
    for c, s, r, k, t_c in zip(centre, tr["station"][sw], tr["rotor"][sw],
                               tr["photodiode"][sw], tr["t_true"][sw]):
        g = np.floor(t_c / SLOT_S)
        t_flash = g * SLOT_S + s * FLASH_SPACING_S

        def f(t):
            a = ideal_angles(st[s].pose.to_station(P0 + t * V + pd_local[k]))[r]
            return t_flash + (a + np.pi / 2) / OMEGA - t
        t_exact = brentq(f, g * SLOT_S, (g + 1) * SLOT_S, xtol=1e-13)
        worst = max(worst, abs(c - t_exact))
        # had the body been frozen at the slot start, the crossing would be this far off
        shift = max(shift, abs(f(g * SLOT_S) + g * SLOT_S - t_exact))
    assert worst < 1.0 / TICK_HZ                               # one 84 MHz tick
    assert shift > 20.0 / TICK_HZ                              # the motion does matter


def test_humanoid_motion_plugs_in():
    mm = pytest.importorskip("twin.motion")
    sc = load_scene(ROOT / "scenes" / "jig.toml")              # stations and optics only
    rig = load_rig(ROOT / "scenes" / "rigs" / "hardware_stack.toml")
    rig.nodes[0].body = "node_chest"
    motion = mm.load_motion(ROOT / "scenes" / "motions" / "gait_in_place.toml")
    hsc = dataclasses.replace(sc, mjcf=ROOT / "scenes" / "humanoid.xml", rig=rig, jig=None)
    res = twin.simulate(hsc, 0.5, seed=2, motion=motion)
    assert res.node_truth.positions.shape == (61, 1, 3)
    assert np.ptp(res.node_truth.positions[:, 0, 2]) > 0      # it moves
    assert len(res.pulses) > 0


def test_a_looped_walk_stops_drifting_at_its_duration():
    """walk_across (1.2 m/s for 3.5 s, looped gait): a 20 s run stays where the walk ended
    instead of leaving the room (its truth once went past the readers' 20 m range)."""
    import mujoco
    from twin.motion import load_motion

    root = Path(__file__).resolve().parent.parent
    m = load_motion(root / "scenes" / "motions" / "walk_across.toml")
    model = mujoco.MjModel.from_xml_path(str(root / "scenes" / "humanoid.xml"))
    q = m.qpos(model, np.array([0.0, 3.5, 10.0, 20.0]))
    x = q[:, 0]
    assert x[1] - x[0] == pytest.approx(1.2 * 3.5, abs=0.1)
    assert np.all(np.abs(x[2:] - x[1]) < 0.1)

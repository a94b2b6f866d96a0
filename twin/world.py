"""The true world versus the believed one: the twin's static error sources (config.Noise).

The scene holds what the user believes (surveyed station poses, nominal photodiode positions,
the jig's nominal pose).  The twin draws the true values from them, seeded, and simulates
with the true ones; captures carry the believed ones, truth files the true ones.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from lighthouse.config import Noise, Node, Photodiode, Rig, Scene, Station
from lighthouse.geometry import Calibration, StationPose, euler_to_rotation

# One independent random stream per error source, so that switching one source off leaves
# the draws of the others unchanged (an error budget compares like with like).
STREAMS = ("stations", "rig", "jig", "timing", "faults", "measure")


def rngs(seed: int) -> dict[str, np.random.Generator]:
    kids = np.random.SeedSequence(seed).spawn(len(STREAMS))
    return {name: np.random.default_rng(k) for name, k in zip(STREAMS, kids)}


def true_stations(stations: list[Station], noise: Noise, rng) -> list[Station]:
    out = []
    for s in stations:
        dp = rng.normal(0.0, noise.station_position_sigma_m, 3)
        dr = rng.normal(0.0, np.radians(noise.station_orientation_sigma_deg), 3)
        pose = StationPose(s.pose.position + dp, s.pose.rotation * Rotation.from_rotvec(dr))
        cal = copy.deepcopy(s.calibration) if noise.calibration else Calibration()
        out.append(replace(s, pose=pose, calibration=cal, ootx=dict(s.ootx)))
    return out


def believed_stations(stations: list[Station], noise: Noise) -> list[Station]:
    """What the user knows: surveyed poses with the survey's uncertainty (the twin's station
    errors, declared as position_sigma_m / orientation_sigma_deg), and the calibration the
    stations' OOTX sends (zero when the twin's calibration errors are off, so believing it
    stays right)."""
    return [replace(s, calibration=copy.deepcopy(s.calibration) if noise.calibration
                    else Calibration(), ootx=dict(s.ootx),
                    position_sigma_m=float(noise.station_position_sigma_m),
                    orientation_sigma_deg=float(noise.station_orientation_sigma_deg))
            for s in stations]


def believed_rig(rig: Rig, noise: Noise, rig_true: Rig | None = None, rng=None) -> Rig:
    """The rig as designed, declaring the placement and mount tolerances the twin applies;
    each distance it declares measured ([[construction.distances]]) read off the true rig
    with the measurement's error (noise.rig_measurement_sigma_m), as the user would after
    assembly."""
    mounts = {k: float(getattr(noise, k)) for k in ("node_mount_position_sigma_m",
                                                    "node_mount_angle_sigma_deg")
              if getattr(noise, k) > 0}
    construction = {**rig.construction, **mounts}
    if rig_true is not None and rig.construction.get("distances"):
        at = {f"{n.name}/{p.name}": p.position for n in rig_true.nodes for p in n.photodiodes}
        sigma = float(noise.rig_measurement_sigma_m)
        construction["distances"] = [
            {**d, "distance_m": float(np.linalg.norm(at[d["between"][1]] - at[d["between"][0]])
                                      + (rng.normal(0.0, sigma) if sigma > 0 else 0.0)),
             "sigma_m": sigma} for d in rig.construction["distances"]]
    return Rig([replace(n, photodiode_position_sigma_m=float(noise.photodiode_position_sigma_m))
                for n in rig.nodes], rig.source, construction)


def true_rig(rig: Rig, noise: Noise, rng) -> Rig:
    nodes = []
    for n in rig.nodes:
        pds = [Photodiode(p.name, p.channel,
                          p.position + rng.normal(0.0, noise.photodiode_position_sigma_m, 3),
                          p.normal.copy()) for p in n.photodiodes]
        nodes.append(Node(n.name, pds, n.body, n.prior_cone_deg))
    if noise.node_mount_position_sigma_m > 0 or noise.node_mount_angle_sigma_deg > 0:
        # drawn after every photodiode, so that scenes without mount errors keep their draws
        for n in nodes:
            c = n.positions.mean(axis=0)
            turn = Rotation.from_rotvec(rng.normal(0.0, np.radians(noise.node_mount_angle_sigma_deg), 3))
            shift = rng.normal(0.0, noise.node_mount_position_sigma_m, 3)
            for p in n.photodiodes:
                p.position = c + shift + turn.apply(p.position - c)
                p.normal = turn.apply(p.normal)
    return Rig(nodes, rig.source, dict(rig.construction))


@dataclass
class Pose:
    position: np.ndarray  # (3,) world
    rotation: Rotation    # world_from_node


def jig_pose(scene: Scene, name: str | None) -> Pose:
    """The nominal (believed) pose of the jig node at jig pose `name` (default: the first)."""
    jig = scene.jig
    if jig is None:
        raise ValueError(f"scene {scene.name!r} has no [jig]")
    if name is None:
        name = next(iter(jig.poses))
    if name not in jig.poses:
        raise ValueError(f"no jig pose {name!r} (have {', '.join(jig.poses)})")
    p = jig.poses[name]
    rot = euler_to_rotation(*np.radians([jig.alpha_deg, jig.beta_deg, p.gamma_deg]))
    return Pose(jig.pose_xyz(p), rot)


def true_jig_pose(nominal: Pose, noise: Noise, rng) -> Pose:
    dp = rng.normal(0.0, noise.jig_position_sigma_m, 3)
    da = rng.normal(0.0, np.radians(noise.jig_angle_sigma_deg), 3)
    return Pose(nominal.position + dp, euler_to_rotation(*da) * nominal.rotation)

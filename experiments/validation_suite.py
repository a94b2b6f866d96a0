"""The validation suite format (docs/validation.md): a TOML file of cases, checked key by key;
anything unknown is an InputError naming the file and the field."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import twin
from lighthouse import config
from lighthouse.errors import InputError

from . import validation_figures as reg

CASE_KEYS = {"name", "description", "kind", "scene", "motion", "jig_pose", "stations", "seconds",
             "start_s", "seed", "ideal", "noise", "faults", "estimator", "max", "min",
             "recording", "device", "poses"}
ESTIMATOR_KEYS = {"stage", "solver", "sigma_deg", "calibrated", "prior", "tracker"}
STAGES = ("estimate", "track")
SOLVERS = ("lm", "nelder-mead")
PRIORS = ("rig", "body", "default")
TRACKER_MODES = ("stated", "auto")
# record-stream edits beside the twin's own faults (twin.Faults): what the board's transport
# does to the records after the twin emitted them (docs/faults.md)
RECORD_FAULTS = {"lost_bursts", "counter_bits"}


# ---------------------------------------------------------------- the suite
@dataclass
class Case:
    name: str
    kind: str                          # validation_figures.TWIN or LIBSURVIVE
    description: str = ""
    scene: str | None = None
    motion: str | None = None
    jig_pose: str | None = None
    stations: str | None = None
    seconds: float = 2.0
    start_s: float = 0.0
    seed: int = 0
    ideal: bool = False
    noise: dict = field(default_factory=dict)       # config.Noise fields
    faults: dict = field(default_factory=dict)      # twin.Faults fields + RECORD_FAULTS
    stage: str = "estimate"
    solver: str = "lm"
    sigma_deg: float = 2.5
    calibrated: bool = True
    prior: object = "rig"              # PRIORS, or {"cone_deg", "width_deg"}
    tracker: str = "stated"
    recording: str | None = None
    device: str = "HMD"
    poses: bool = False
    nodes: list = field(default_factory=list)
    max: dict = field(default_factory=dict)         # figure name -> limit
    min: dict = field(default_factory=dict)
    source: str = ""                   # suite file, for messages


@dataclass
class Tolerance:
    relative: float = 0.0
    absolute: float = 0.0

    def allowed(self, base: float) -> float:
        return self.absolute + self.relative * abs(base)


@dataclass
class Suite:
    path: Path
    name: str
    description: str
    cases: list[Case]
    tolerance: Tolerance
    figure_tolerance: dict            # registry figure name -> Tolerance


def _resolve(base: Path, value: str, root: Path | None = None) -> Path:
    """A path in a suite: relative to the suite file, else to the repository root."""
    p = Path(value)
    if p.is_absolute():
        return p
    for cand in (base / p, (root or base) / p):
        if cand.exists():
            return cand.resolve()
    return (base / p).resolve()


def repo_root() -> Path:
    return Path(__file__).resolve().parent.parent


def _tolerance(f: config.Fields) -> Tolerance:
    f.only({"relative", "absolute", "figures"})
    return Tolerance(f.number("relative", 0.0, min=0.0) if f.has("relative") else 0.0,
                     f.number("absolute", 0.0, min=0.0) if f.has("absolute") else 0.0)


def _faults(f: config.Fields) -> dict:
    """[case.faults] -> keyword arguments of twin.Faults (+ the record edits), checked."""
    defaults = {fl.name: (fl.default if fl.default is not dataclasses.MISSING
                          else fl.default_factory()) for fl in dataclasses.fields(twin.Faults)}
    out = {}
    for k in f.t:
        if k == "lost_bursts":
            v = f.get(k)
            if (not isinstance(v, list) or len(v) != 3
                    or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in v)
                    or v[1] > v[2]):
                raise f.error(k, f"expected [bursts, min records, max records], got {v!r}")
            out[k] = list(v)
        elif k == "counter_bits":
            out[k] = f.integer(k, min=8, max=32)
        elif k not in defaults:
            raise f.error(k, "unknown key (known: " + ", ".join(sorted(set(defaults) | RECORD_FAULTS))
                          + "; twin/faults.py)")
        elif k == "blocked":
            v = f.get(k)
            ok = isinstance(v, list) and all(
                isinstance(b, list) and len(b) == 3 and isinstance(b[0], int)
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in b)
                for b in v)
            if not ok:
                raise f.error(k, f"expected [[station index, t0 s, t1 s], ...], got {v!r}")
            out[k] = [(int(b[0]), float(b[1]), float(b[2])) for b in v]
        elif k == "stations_present":
            v = f.get(k)
            if not isinstance(v, list) or not all(isinstance(x, int) and not isinstance(x, bool)
                                                  for x in v):
                raise f.error(k, f"expected a list of station indices, got {v!r}")
            out[k] = list(v)
        elif isinstance(defaults[k], tuple):
            out[k] = tuple(float(x) for x in f.vector(k, len(defaults[k])))
        elif isinstance(defaults[k], int):
            out[k] = f.integer(k, min=0)
        else:
            out[k] = f.number(k, min=0.0)
    for k in ("reflection_p", "sync_drop_p"):
        if k in out and out[k] > 1:
            raise f.error(k, f"a probability, got {out[k]}")
    return out


def _thresholds(cf: config.Fields, key: str, case: Case) -> dict:
    if not cf.has(key):
        return {}
    tf = cf.table(key)
    out = {}
    for name in tf.t:
        try:
            fig, _ = reg.lookup(name, case.nodes)
        except KeyError as e:
            raise tf.error(name, str(e.args[0])) from None
        if fig.name.startswith("libsurvive.pose_") and not case.poses:
            raise tf.error(name, "a pose-agreement figure: the case needs poses = true")
        if case.kind not in fig.kinds:
            raise tf.error(name, f"a {', '.join(fig.kinds)} figure: a {case.kind} case does not "
                           "report it")
        out[name] = tf.number(name)
    return out


def _case(cf: config.Fields, base: Path, root: Path) -> Case:
    cf.only(CASE_KEYS)
    name = cf.string("name")
    if not all(c.isalnum() or c in "_-" for c in name):
        raise cf.error("name", f"letters, digits, _ and - only, got {name!r}")
    kind = cf.string("kind", reg.TWIN)
    if kind not in (reg.TWIN, reg.LIBSURVIVE):
        raise cf.error("kind", f"expected {reg.TWIN} or {reg.LIBSURVIVE}, got {kind!r}")
    c = Case(name, kind, description=cf.get("description", "") or "", source=str(cf.path))
    if kind == reg.LIBSURVIVE:
        for k in ("scene", "motion", "jig_pose", "stations", "noise", "faults", "estimator"):
            if cf.has(k):
                raise cf.error(k, "not a key of a libsurvive case (recording, device, poses)")
        c.recording = str(_resolve(base, cf.string("recording"), root))
        if not Path(c.recording).is_file():
            raise cf.error("recording", f"file not found: {c.recording}")
        c.device = cf.string("device", "HMD")
        c.poses = cf.boolean("poses", False)
    else:
        for k in ("recording", "device", "poses"):
            if cf.has(k):
                raise cf.error(k, "a key of libsurvive cases only")
        scene_path = _resolve(base, cf.string("scene"), root)
        scene = config.load_scene(scene_path)
        c.scene = str(scene_path)
        if cf.has("motion"):
            from twin.motion import resolve_motion
            cand = _resolve(base, cf.string("motion"), root)
            try:
                c.motion = str((cand if cand.is_file() else resolve_motion(cf.string("motion")))
                               .resolve())
            except InputError as e:
                raise cf.error("motion", e.message) from None
        if cf.has("jig_pose"):
            pose = cf.string("jig_pose")
            if scene.jig is None or pose not in scene.jig.poses:
                raise cf.error("jig_pose", f"no jig pose {pose!r} in {scene_path.name} (known: "
                               f"{sorted(scene.jig.poses) if scene.jig else []})")
            c.jig_pose = pose
        if cf.has("stations"):
            st = _resolve(base, cf.string("stations"), root)
            config.load_stations(st)
            c.stations = str(st)
        c.seconds = cf.number("seconds", min=0.1)
        c.start_s = cf.number("start_s", 0.0, min=0.0) if cf.has("start_s") else 0.0
        c.seed = cf.integer("seed", 0, min=0)
        c.ideal = cf.boolean("ideal", False)
        c.noise = dict(cf.get("noise", {}) or {})
        config.override(scene.noise, c.noise, cf.path, cf.name("noise"))
        c.faults = _faults(cf.table("faults", {}))
        ef = cf.table("estimator", {})
        ef.only(ESTIMATOR_KEYS)
        c.stage = ef.string("stage", "estimate")
        if c.stage not in STAGES:
            raise ef.error("stage", f"expected one of {STAGES}, got {c.stage!r}")
        c.solver = ef.string("solver", "lm")
        if c.solver not in SOLVERS:
            raise ef.error("solver", f"expected one of {SOLVERS}, got {c.solver!r}")
        c.sigma_deg = ef.number("sigma_deg", 2.5, min=1e-6) if ef.has("sigma_deg") else 2.5
        c.calibrated = ef.boolean("calibrated", True)
        pr = ef.get("prior", "rig")
        if isinstance(pr, dict):
            pf = ef.table("prior")
            pf.only({"cone_deg", "width_deg"})
            c.prior = {"cone_deg": pf.number("cone_deg", min=1.0, max=180.0),
                       "width_deg": pf.number("width_deg", 5.0, min=1e-3)
                       if pf.has("width_deg") else 5.0}
        elif pr not in PRIORS:
            raise ef.error("prior", f"expected one of {PRIORS} or a table {{cone_deg, width_deg}}, "
                           f"got {pr!r}")
        else:
            c.prior = pr
        c.tracker = ef.string("tracker", "stated")
        if c.tracker not in TRACKER_MODES:
            raise ef.error("tracker", f"expected one of {TRACKER_MODES}, got {c.tracker!r}")
        # a setting the stage does not use is an error, never ignored
        for k in (("solver", "sigma_deg", "prior") if c.stage == "track" else ("tracker",)):
            if ef.has(k):
                raise ef.error(k, f"not a setting of stage {c.stage!r}")
        c.nodes = [n.name for n in scene.rig.nodes]
    c.max = _thresholds(cf, "max", c)
    c.min = _thresholds(cf, "min", c)
    return c


def load_suite(path) -> Suite:
    """Read and check a suite file (docs/validation.md).  Raises InputError (file, field) for
    anything unknown or malformed: a case key, a figure name, a node, a value."""
    path = Path(path)
    top = config.Fields(config.read_document(path), path, "")
    top.only({"suite", "tolerance", "case"})
    sf = top.table("suite", {})
    sf.only({"name", "description"})
    tf = top.table("tolerance", {})
    tol = _tolerance(tf)
    fig_tol = {}
    if tf.has("figures"):
        ff = tf.table("figures")
        for name in ff.t:
            if name not in reg.CASE_FIGURES and name not in reg.NODE_FIGURES:
                raise ff.error(name, "unknown figure (give the registry name: a case figure, or a "
                               "node figure without the node; docs/validation.md)")
            sub = ff.table(name)
            sub.only({"relative", "absolute"})
            fig_tol[name] = _tolerance(sub)
    base, root = path.resolve().parent, repo_root()
    cases = [_case(cf, base, root) for cf in top.tables("case")]
    names = [c.name for c in cases]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(path, "case.name", f"must be unique, repeated: {', '.join(dup)}")
    return Suite(path, sf.string("name", path.stem), sf.get("description", "") or "", cases,
                 tol, fig_tol)

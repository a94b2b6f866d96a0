"""`lhtwin estimate` loads only what it uses (issue 9: start-up is part of its CPU budget).

scipy.spatial alone is about 0.33 s of import against the 0.70 s that libsurvive takes for the
whole real headset stream; numba, matplotlib, mujoco and tqdm (without a terminal to draw a
bar on) cost tenths more.  The real command runs in a subprocess on the real headset capture
and reports every module it loaded, so that an import creeping back onto the path fails here.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lighthouse import libsurvive as ls

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / ".." / "shared" / "data" / "libsurvive-lh1" / "hmd.rec.gz"
pytestmark = pytest.mark.skipif(not REC.exists(), reason="real capture not available")

# Heavy packages the estimate path does without.  numba: this 15 s stream is below the size
# where estimator.lm.choose_backend loads the compiled kernel.
NOT_LOADED = ("scipy", "numba", "matplotlib", "mujoco", "tqdm", "dask", "distributed",
              "rerun", "pxr", "serial")

# The command as `python -m lhtwin.cli` runs it, writing sys.modules' names at exit.
PROBE = ("import atexit, json, runpy, sys\n"
         "out = sys.argv.pop(1)\n"
         "atexit.register(lambda: open(out, 'w').write(json.dumps(sorted(sys.modules))))\n"
         "runpy.run_module('lhtwin.cli', run_name='__main__', alter_sys=True)\n")


@pytest.fixture(scope="module")
def headset(tmp_path_factory):
    d = tmp_path_factory.mktemp("startup")
    return ls.import_recording(REC, d)["HMD"]["angles"]


def _loaded(tmp_path, *args) -> set[str]:
    out = tmp_path / "modules.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", PROBE, str(out), *map(str, args)], env=env,
                       capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    return set(json.loads(out.read_text()))


@pytest.mark.parametrize("extra", [(), ("--frame", "head")])
def test_estimate_loads_no_heavy_package(headset, tmp_path, extra):
    poses = tmp_path / "hmd.poses.csv"
    mods = _loaded(tmp_path, "estimate", headset, "-o", poses, *extra)
    # the probe saw the real path: the batched LM, the motion within a cycle, the writer
    assert {"estimator.batch", "estimator.intracycle", "lighthouse.formats"} <= mods
    assert poses.stat().st_size > 0 and (tmp_path / "hmd.poses.meta.json").is_file()
    heavy = sorted(m for m in mods if m.split(".")[0] in NOT_LOADED)
    assert not heavy, f"lhtwin estimate imported {heavy[:8]}"

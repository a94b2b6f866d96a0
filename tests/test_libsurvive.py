"""The firmware decoder against libsurvive on a real Vive capture (two V1 stations)."""
import json
from pathlib import Path

import pytest

from lighthouse.libsurvive import compare_libsurvive, read_recording, station_to_lh

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "libsurvive-lh1"
REC = DATA / "hmd.rec.gz"
pytestmark = pytest.mark.skipif(not REC.exists(), reason="real capture not available")


@pytest.fixture(scope="module")
def result():
    return compare_libsurvive(REC, device="HMD")


def test_reading():
    rec = read_recording(REC, "HMD")
    assert rec.n_channels == 32                 # from CONFIG, not assumed
    assert len(rec.pulses) == 46848 and len(rec.angles) == 22315
    assert station_to_lh(0) == 1 and station_to_lh(1) == 0


def test_matches_libsurvive(result):
    # measured: 22315 of 22315 reproduced; differences 2.5e-7 rad median (6-decimal print
    # and float32), 8.3e-6 max = 1 tick, on 13 angles just after the capture's 32-bit
    # wrap (libsurvive's apply_mod_offset uses 0xFFFFFFFF, not 2^32, across a rollover)
    assert result["matched_fraction"] >= 0.995
    assert result["max_abs_diff_rad"] <= 1e-5
    assert result["median_abs_diff_rad"] <= 1e-6
    assert result["mapping_check"]["rule_matches"] == result["n_matched"]
    assert result["mapping_check"]["swapped_matches"] == 0
    # no decoded angle on a pulse that libsurvive assigned to another station or axis
    assert result["n_decoded_conflicting"] == 0
    # extra angles: libsurvive's warm-up (200 pulses, confidence > 80) emits none
    assert result["n_decoded_extra"] <= 0.02 * result["n_reference"]
    st = result["stats"]
    assert st["lock_losses"] == 0 and st["late"] == 0


def test_ootx(result):
    ref = json.loads((DATA / "lighthouses.json").read_text())
    for lh in ("0", "1"):
        got, want = result["ootx"][lh], ref[f"lighthouse{lh}"]
        assert got is not None
        assert got["id"] == want["id_hex"]
        for k, rk in (("phase", "fcalphase"), ("tilt", "fcaltilt"), ("curve", "fcalcurve"),
                      ("gibphase", "fcalgibpha"), ("gibmag", "fcalgibmag")):
            assert got[k] == pytest.approx([float(x) for x in want[rk]], abs=1e-6)
        assert got["mode"] == int(want["mode"])
    assert result["stats"]["ootx_crc_errors"] == 0


def test_bad_recordings_name_file_and_field(tmp_path):
    from lighthouse.errors import InputError

    with pytest.raises(InputError, match="file not found"):
        read_recording(tmp_path / "nope.rec.gz", "HMD")
    with pytest.raises(InputError, match="device 'NOPE'.*HMD"):
        read_recording(REC, "NOPE")
    bad = tmp_path / "bad.rec"
    bad.write_text("0.1 HMD C 3 100 x\n")
    with pytest.raises(InputError, match="line 1"):
        read_recording(bad, "HMD")


def test_truncated_gzip_keeps_the_lines_before_the_cut(tmp_path, capsys):
    import gzip
    with gzip.open(REC, "rb") as f:
        head = f.read(2_000_000)
    part = tmp_path / "part.rec.gz"
    part.write_bytes(gzip.compress(head)[:300_000])   # a .gz cut mid-stream
    rec = read_recording(part, "HMD")
    assert len(rec.pulses) > 1000
    assert "truncated" in capsys.readouterr().err

"""The firmware's own build and tests, driven through its CMake workflow presets
(firmware/CMakePresets.json): host unit tests with sanitizers, both board images with their
size budget, the core's tests and golden vectors on an emulated Cortex-M4, and a brief fuzz
run.  Each is skipped only when its toolchain is not installed (scripts/setup.sh installs
all of them, and CI runs them)."""
import os
import shutil
import subprocess
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"


def workflow(preset):
    r = subprocess.run(["cmake", "--workflow", "--preset", preset], cwd=FIRMWARE,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    return r.stdout


needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                               reason="arm-none-eabi-gcc not installed")


def test_host_unit_tests_with_sanitizers():
    out = workflow("host")
    assert "100% tests passed" in out


@needs_arm
@pytest.mark.parametrize("board", ["hardware_stack", "core15"])
def test_board_images_build_within_budget(board):
    workflow(board)
    # the post-link size report (firmware/target/size_report.py); a no-op rebuild keeps the last
    report = (FIRMWARE / "build" / board / "target" / f"{board}.size.txt").read_text()
    assert f"TOTAL {board}.elf" in report
    if board == "core15":
        assert "within budget" in report


@needs_arm
@pytest.mark.skipif(shutil.which("qemu-system-arm") is None, reason="qemu-system-arm not installed")
def test_core_on_emulated_cortex_m4():
    out = workflow("qemu")
    assert "100% tests passed" in out and "golden" in out


@pytest.mark.skipif(shutil.which("clang") is None, reason="clang not installed")
def test_fuzz_briefly(tmp_path):
    env = dict(os.environ, LH_FUZZ_BUILD=str(tmp_path / "fuzz"))
    r = subprocess.run(["sh", str(FIRMWARE / "fuzz" / "run.sh"), "10"], cwd=FIRMWARE, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # the regression inputs the fuzzer once found (firmware/fuzz/regressions) stay fixed
    for f in sorted((FIRMWARE / "fuzz" / "regressions").glob("*")):
        t = "decoder" if f.name.startswith("decoder") else "reader"
        rr = subprocess.run([str(tmp_path / "fuzz" / f"fuzz_{t}"), str(f)], capture_output=True,
                            text=True, timeout=60)
        assert rr.returncode == 0 and "runtime error" not in rr.stderr, rr.stderr[-2000:]

"""Builds the project's two C libraries for their ctypes bindings.

- lighthouse/_lhcore: the firmware's portable decoder core, the same C code the boards run
  (firmware/src); lighthouse/firmware.py loads it.
- estimator/_lmcore: the estimator's batched Levenberg-Marquardt (estimator/lm_core.c, host
  code); estimator/lm_core.py loads it.

Each is built as a setuptools extension so that `pip install -e .` builds it, but exports a
plain C API, not a Python module: ctypes opens it by path.
"""
from pathlib import Path

from setuptools import Extension, setup

CORE = sorted(str(p) for p in Path("firmware/src").glob("lh_*.c"))
C11 = ["-std=c11", "-O2", "-Wall", "-Wextra"]   # no -ffast-math: results equal the references

setup(
    ext_modules=([] if not CORE else [
        Extension(
            "lighthouse._lhcore",
            sources=CORE,
            include_dirs=["firmware/include"],
            # the host build decodes the twin's 4-station what-if too (boards keep the
            # header's default of 2: lh_decoder.h)
            define_macros=[("LH_MAX_STATIONS", "4")],
            extra_compile_args=C11,
            py_limited_api=False,
        )
    ]) + [
        Extension(
            "estimator._lmcore",
            sources=["estimator/lm_core.c"],
            depends=["estimator/lm_core.h"],
            extra_compile_args=C11,
            libraries=["m"],
            py_limited_api=False,
        )
    ]
)

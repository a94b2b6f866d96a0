"""Builds the firmware's portable decoder core as a shared library for the ctypes binding.

The library is the same C code the boards run (firmware/src); lighthouse/firmware.py loads it.
It is built as a setuptools extension so that `pip install -e .` builds it, but it exports
a plain C API, not a Python module: ctypes opens it by path.
"""
from pathlib import Path

from setuptools import Extension, setup

CORE = sorted(str(p) for p in Path("firmware/src").glob("lh_*.c"))

setup(
    ext_modules=[] if not CORE else [
        Extension(
            "lighthouse._lhcore",
            sources=CORE,
            include_dirs=["firmware/include"],
            # the host build decodes the twin's 4-station what-if too (boards keep the
            # header's default of 2: lh_decoder.h)
            define_macros=[("LH_MAX_STATIONS", "4")],
            extra_compile_args=["-std=c11", "-O2", "-Wall", "-Wextra"],
            py_limited_api=False,
        )
    ]
)

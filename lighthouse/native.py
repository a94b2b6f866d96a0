"""Finding the project's compiled libraries (built by setup.py next to their binding module).

Each is a plain C API opened with ctypes (lighthouse/firmware.py: the firmware core,
lighthouse/_lhcore*; estimator/lm_core.py: the batched LM, estimator/_lmcore*)."""
from __future__ import annotations

from pathlib import Path

BUILD_HINT = ("`pip install -e . --no-build-isolation` (or `python setup.py build_ext --inplace`) "
              "at the repository root")


class LibraryMissing(ImportError):
    """A compiled library of the project is not built."""


def find_library(folder, stem: str, what: str) -> Path:
    """The newest folder/stem*.so (or .pyd, .dylib).  Raises LibraryMissing naming what it is
    and how to build it."""
    here = Path(folder).resolve()
    cands = [p for ext in ("so", "pyd", "dylib") for p in here.glob(f"{stem}*.{ext}")]
    if not cands:
        raise LibraryMissing(f"{what} {here.name}/{stem}*.so is missing in {here}: build it with "
                             f"{BUILD_HINT}")
    return max(cands, key=lambda p: p.stat().st_mtime)

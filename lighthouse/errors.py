"""The one error type for bad input: it names the file, the field and what was wrong.

The CLI prints it as a single line and exits non-zero; no traceback reaches a user for a
missing or malformed scene, rig, station, capture or angles file.
"""
from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    def __init__(self, path: str | Path | None, field: str | None, message: str):
        self.path = str(path) if path is not None else None
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.path, self.field) if p]
        return ": ".join(parts + [self.message])

"""The error types for bad input and for a bad environment: each names the file, the field
and what was wrong.

The CLI prints one as a single line and exits 2 (InputError: the user's file or option is
wrong) or 1 (EnvironmentProblem: the disk, a folder, a port); no traceback reaches a user
for a missing or malformed scene, rig, station, capture or angles file.
"""
from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    exit_code = 2

    def __init__(self, path: str | Path | None, field: str | None, message: str):
        self.path = str(path) if path is not None else None
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.path, self.field) if p]
        return ": ".join(parts + [self.message])


class EnvironmentProblem(InputError):
    """Not the input's fault: an output that cannot be written, a port that cannot open."""

    exit_code = 1

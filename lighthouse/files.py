"""Writing output files so that nothing recorded is ever lost.

Every writer of the project goes through `atomic_path` / `atomic_write`: the bytes go to a
temporary file in the destination's folder and are renamed over the destination only once
complete, so a full disk, a crash or Ctrl-C leaves the old file (or none), never half of one.
`check_output` refuses an output that is one of the command's inputs, or an existing capture
without force, before any work is done.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .errors import EnvironmentProblem, InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def check_output(path, *, inputs=(), force: bool = False, protect_existing: bool = False,
                 option: str = "-o") -> Path:
    """The output path, checked before any work: not a folder, its folder creatable, not one
    of `inputs`, and (protect_existing: a capture, a recording) not an existing file unless
    force.  Creates the folder.

    Raises InputError (exit 2) for an output that would overwrite an input or an existing
    capture, EnvironmentProblem (exit 1) for a path that cannot be a file."""
    path = Path(path)
    if path.is_dir():
        raise EnvironmentProblem(path, option, "is a folder: give a file name")
    _parents_are_folders(path, option)
    for inp in inputs:
        if inp is not None and Path(inp).exists() and path.exists() and \
                os.path.samefile(inp, path):
            raise InputError(path, option, f"is the input {inp}: writing would destroy it; "
                             "choose another output")
    if protect_existing and path.exists() and not force:
        raise InputError(path, option, "exists: a recorded capture is never overwritten; "
                         "choose another name or pass --force")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise EnvironmentProblem(path, option, f"cannot create the folder: "
                                 f"{e.strerror or e}") from None
    return path


def check_folder(path, option: str = "--out") -> Path:
    """An output folder, checked before any work: not a file, nor under one.

    Raises EnvironmentProblem (exit 1)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EnvironmentProblem(path, option, "is a file: give a folder")
    _parents_are_folders(path, option)
    return path


def _parents_are_folders(path: Path, option: str) -> None:
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise EnvironmentProblem(path, option, f"{parent} is a file, not a folder")
            return


@contextmanager
def atomic_path(path):
    """A temporary path beside `path` (same suffix, for writers that pick the format by it);
    renamed over `path` when the block ends without an exception, removed otherwise.  A
    symbolic link keeps pointing where it did; a device or a pipe is written in place."""
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()   # replace the file it points to, never the link
    if path.exists() and not path.is_file():
        yield path   # a device or a pipe (/dev/null, /dev/stdout): written in place, never replaced
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def is_special(path) -> bool:
    """A device or a pipe (/dev/null, /dev/stdout): written in place, and no sidecar beside it."""
    path = Path(path)
    return path.exists() and not path.is_file() and not path.is_dir()


@contextmanager
def atomic_write(path, mode: str = "w", **open_kw):
    """open() for writing, through `atomic_path`: flushed and synced before the rename.

    Raises EnvironmentProblem naming the file when it cannot be written (a full disk)."""
    try:
        with atomic_path(path) as tmp:
            with open(tmp, mode, **open_kw) as f:
                yield f
                f.flush()
                if not is_special(tmp):
                    os.fsync(f.fileno())
    except OSError as e:
        raise EnvironmentProblem(path, None, f"cannot write: {e.strerror or e}") from None

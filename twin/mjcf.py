"""Compiling a scene's MJCF with errors a user can act on.

MuJoCo reports a malformed, empty or binary file, or a missing include, as a ValueError whose
text says what is wrong; here it becomes an InputError naming the file.  Files referenced by
the model (include, mesh, texture, height field) must lie inside the MJCF's folder: a scene
is a folder that can be copied or shared as a whole, and nothing outside it is read.
"""
from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco

from lighthouse.errors import InputError

#: Above this size a compile takes long enough (MuJoCo: ~2 min for 19 MB) to say so.
ANNOUNCE_BYTES = 2_000_000


def _check_references(path: Path) -> None:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise InputError(path, None, f"not valid MJCF (XML): {e}") from None
    except (OSError, ValueError) as e:
        raise InputError(path, None, f"cannot read MJCF: {e}") from None
    if root.tag != "mujoco":
        raise InputError(path, None, f"not MJCF: the top element is <{root.tag}>, not <mujoco>")
    folder = path.parent.resolve()
    for el in root.iter():
        for attr in ("file", "meshdir", "texturedir", "assetdir"):
            ref = el.get(attr)
            if ref is None:
                continue
            target = (folder / ref).resolve()
            if target != folder and folder not in target.parents:
                raise InputError(path, f"<{el.tag} {attr}={ref!r}>", "refers outside the "
                                 f"scene's folder {folder}: copy the file into it")
            if el.tag == "include" and target.is_file():
                _check_references(target)


def compile_mjcf(path, edit=None) -> mujoco.MjModel:
    """The compiled model of an MJCF file; edit(spec) may add to it before compiling.

    Raises InputError for a missing, malformed, empty or binary file, a reference outside its
    folder, or anything MuJoCo's compiler rejects."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "MJCF file not found")
    if path.stat().st_size == 0:
        raise InputError(path, None, "empty MJCF file")
    _check_references(path)
    if path.stat().st_size > ANNOUNCE_BYTES:
        print(f"{path}: compiling {path.stat().st_size / 1e6:.0f} MB of MJCF (MuJoCo; this can "
              "take minutes)...", file=sys.stderr, flush=True)
    try:
        if edit is None:
            return mujoco.MjModel.from_xml_path(str(path))
        spec = mujoco.MjSpec.from_file(str(path))
        edit(spec)
        return spec.compile()
    except ValueError as e:
        msg = " ".join(str(e).split())
        raise InputError(path, None, f"MuJoCo cannot compile it: {msg[:300]}") from None

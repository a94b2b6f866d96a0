"""The capture board's timer and pulse record, read from firmware/include/lh_wire.h.

lh_wire.h is the one declaration of the board (design.md); this module is the twin's only
reader of it.  If the firmware binding (lighthouse.firmware) offers board_info(), its values win.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from lighthouse.firmware import PULSE_DTYPE  # noqa: F401  (the one declaration; re-exported)
from lighthouse.firmware import header_defines

WIRE_H = Path(__file__).resolve().parent.parent / "firmware" / "include" / "lh_wire.h"

@dataclass(frozen=True)
class Board:
    tick_hz: int
    counter_bits: int
    width_max: int
    flag_width_saturated: int
    max_channels: int

    @property
    def counter_mod(self) -> int:
        return 1 << self.counter_bits


@lru_cache(maxsize=None)
def board(path: str | None = None) -> Board:
    """The board's constants from lh_wire.h; tick rate and counter width from
    lighthouse.firmware.board_info() instead when the binding offers it (it reads the same header)."""
    d = header_defines(path or WIRE_H)
    tick_hz, bits = d["LH_BOARD_TICK_HZ"], d["LH_BOARD_COUNTER_BITS"]
    if path is None:
        try:
            from lighthouse import firmware as fw  # optional: the binding may not be built yet
            info = fw.board_info()
            get = info.get if isinstance(info, dict) else (lambda k: getattr(info, k))
            tick_hz, bits = int(get("tick_hz")), int(get("counter_bits"))
        except Exception:  # no binding, not built, or another shape: the header is the source
            pass
    return Board(tick_hz, bits, d["LH_PULSE_WIDTH_MAX"], d["LH_PULSE_F_WIDTH_SATURATED"],
                 d["LH_BOARD_MAX_CHANNELS"])

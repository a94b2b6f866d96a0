"""The serial rate is one constant, LH_UART_BAUD in firmware/include/lh_wire.h: the board
image uses it for USART1 and the host gets it from the built library."""
import re
from pathlib import Path

from lighthouse import firmware as fw

FW = Path(__file__).resolve().parent.parent / "firmware"


def test_uart_baud_declared_once():
    hits = []
    for f in list(FW.rglob("*.h")) + list(FW.rglob("*.c")):
        if "build" in f.relative_to(FW).parts:
            continue
        hits += [(f.name, v) for v in re.findall(r"#define\s+LH_UART_BAUD\s+(\d+)u", f.read_text())]
    assert hits == [("lh_wire.h", "2000000")]
    assert fw.UART_BAUD == fw.board_info()["uart_baud"] == 2_000_000

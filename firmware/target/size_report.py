#!/usr/bin/env python3
"""Post-build size report of a firmware image (run by firmware/target/CMakeLists.txt).

Sections come from `arm-none-eabi-size -A` on the linked ELF; the per-object split comes
from the GNU ld map file, so it counts what is left after --gc-sections (the size of an
object file before linking overstates it).  Flash = everything loaded into flash (vector
table, code, constants, the .data initialisers); RAM = .data + .bss + .ccm + the reserved
main stack.
"""
import argparse
import collections
import re
import subprocess
import sys
from pathlib import Path

FLASH_SECTIONS = {".isr_vector", ".text", ".ARM.extab", ".ARM.exidx", ".init_array", ".data"}
RAM_SECTIONS = {".data", ".bss", ".ccm", ".stack", ".heap"}


def sections(size_tool, elf):
    out = subprocess.run([size_tool, "-A", "-d", str(elf)], check=True, capture_output=True,
                         text=True).stdout
    rows = []
    for line in out.splitlines():
        m = re.match(r"^(\.\S+)\s+(\d+)\s+(\d+)$", line.strip())
        if m:
            rows.append((m.group(1), int(m.group(2)), int(m.group(3))))
    return rows


def object_name(path):
    path = path.strip()
    m = re.match(r"^(.*/)?([^/()]+)\(([^)]+)\)$", path)  # archive(member)
    if m:
        return f"{m.group(2)}({m.group(3)})"
    name = Path(path).name
    return name[:-4] if name.endswith(".obj") else name


def per_object(map_path):
    """{object: {output_section: bytes}} from the 'Linker script and memory map' part."""
    result = collections.defaultdict(lambda: collections.Counter())
    text = Path(map_path).read_text(errors="replace").splitlines()
    try:
        start = next(i for i, l in enumerate(text) if l.startswith("Linker script and memory map"))
    except StopIteration:
        return result
    out_sec = None
    pending = False
    for line in text[start + 1:]:
        m = re.match(r"^(\.[\w.]+)(\s+0x[0-9a-f]+\s+0x[0-9a-f]+)?", line)
        if m and not line.startswith(" "):
            out_sec = m.group(1)
            pending = False
            continue
        if line.startswith("/DISCARD/") or line.startswith("OUTPUT("):
            out_sec = None
            continue
        if out_sec is None:
            continue
        m = re.match(r"^ (\S+)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$", line)
        if m and not m.group(1).startswith("*"):
            if m.group(1) != "*fill*":
                result[object_name(m.group(4))][out_sec] += int(m.group(3), 16)
            pending = False
            continue
        m = re.match(r"^ (\.\S+)$", line)
        if m:
            pending = True
            continue
        m = re.match(r"^\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$", line)
        if m and pending:
            result[object_name(m.group(3))][out_sec] += int(m.group(2), 16)
            pending = False
    return result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", default="arm-none-eabi-size")
    ap.add_argument("--elf", required=True)
    ap.add_argument("--map", required=True)
    ap.add_argument("--out")
    ap.add_argument("--flash-budget", type=int)
    ap.add_argument("--ram-budget", type=int)
    ap.add_argument("--enforce", action="store_true")
    a = ap.parse_args()

    lines = []
    secs = sections(a.size, a.elf)
    flash = sum(s for n, s, _ in secs if n in FLASH_SECTIONS)
    ram = sum(s for n, s, _ in secs if n in RAM_SECTIONS)
    name = Path(a.elf).name
    lines.append(f"== size report: {name}")
    lines.append(f"{'section':<14}{'bytes':>8}  {'address':>10}  region")
    for n, s, addr in secs:
        region = []
        if n in FLASH_SECTIONS:
            region.append("flash")
        if n in RAM_SECTIONS:
            region.append("ccm" if addr >= 0x10000000 and addr < 0x20000000 else "sram")
        if region:
            lines.append(f"{n:<14}{s:>8}  0x{addr:08x}  {'+'.join(region)}")

    objs = per_object(a.map)
    if objs:
        lines.append("")
        lines.append(f"{'object (after gc)':<34}{'flash':>8}{'ram':>8}")
        rows = []
        for obj, c in objs.items():
            f = sum(v for k, v in c.items() if k in FLASH_SECTIONS)
            r = sum(v for k, v in c.items() if k in RAM_SECTIONS)
            if f or r:
                rows.append((obj, f, r))
        for obj, f, r in sorted(rows, key=lambda x: -(x[1] + x[2])):
            lines.append(f"{obj[:33]:<34}{f:>8}{r:>8}")
        lines.append(f"{'(sum of objects; + fill/stack)':<34}{sum(r[1] for r in rows):>8}"
                     f"{sum(r[2] for r in rows):>8}")
    lines.append("")
    lines.append(f"TOTAL {name}: flash {flash} B ({flash / 1024:.1f} KiB), "
                 f"RAM {ram} B ({ram / 1024:.1f} KiB, stack included)")
    status = 0
    if a.flash_budget:
        ok = flash <= a.flash_budget and ram <= a.ram_budget
        lines.append(f"budget: flash {flash}/{a.flash_budget} B, RAM {ram}/{a.ram_budget} B: "
                     + ("within budget" if ok else "OVER BUDGET"))
        if not ok and a.enforce:
            status = 1
    report = "\n".join(lines)
    print(report)
    if a.out:
        Path(a.out).write_text(report + "\n")
    return status


if __name__ == "__main__":
    sys.exit(main())

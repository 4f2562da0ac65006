"""Footprint of the policy in a linked Cortex-M image: flash, static RAM, worst-case stack.

    flash, RAM   from the linker map of the *footprint image* (startup + a main that makes one
                 decision): every input section is attributed to the object it came from, so
                 the policy's own objects, the library helpers they pull in (libgcc, libc) and
                 the harness (startup, semihosting, main) are counted apart.
    stack        the longest path through the call graph from the decision entry point, with
                 each function's frame from gcc's `-fstack-usage` (.su) and the edges from
                 `-fcallgraph-info=su` (.ci); functions compiled elsewhere (libgcc helpers) get
                 their frame and callees from the linked image's disassembly (push / vpush /
                 sub sp prologue, bl / b.w to a function start).

No dependency beyond the standard library and binutils (`arm-none-eabi-objdump`).
"""
from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path


class FootprintError(RuntimeError):
    """A map, .su or .ci file that cannot be read, or a call graph without a bound."""


# ---------------------------------------------------------------- linker map

@dataclass(frozen=True)
class InputSection:
    out: str      # output section: .isr_vector, .text, .data, .bss, ...
    name: str     # input section name: .text.policy_fc_s8, .rodata.W0, ...
    size: int
    obj: str      # the object (or archive(member)) it came from


_MAP_IN = re.compile(r"^ (\.[^\s]+|COMMON)(?:\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*))?$")
_MAP_CONT = re.compile(r"^\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$")
_MAP_OUT = re.compile(r"^(\.[^\s]+)(?:\s+0x([0-9a-f]+)\s+0x([0-9a-f]+))?")


def parse_map(path: str | Path) -> list[InputSection]:
    """Input sections with a nonzero size placed into allocated output sections."""
    lines = Path(path).read_text().splitlines()
    try:
        start = next(i for i, l in enumerate(lines) if l.startswith("Linker script and memory map"))
    except StopIteration:
        raise FootprintError(f"{path}: no 'Linker script and memory map' part (link with -Wl,-Map=...)") from None
    out = ""
    pending: str | None = None
    result: list[InputSection] = []
    for line in lines[start + 1:]:
        if line.startswith("/DISCARD/") or line.startswith("OUTPUT("):
            out = ""
            continue
        m = _MAP_OUT.match(line)
        if m and not line.startswith(" "):
            out = m.group(1)
            pending = None
            continue
        m = _MAP_IN.match(line)
        if m:
            if m.group(2) is None:
                pending = m.group(1)  # name on its own line, numbers on the next
                continue
            name, size, obj = m.group(1), int(m.group(3), 16), m.group(4).strip()
            pending = None
        elif pending is not None and (m2 := _MAP_CONT.match(line)):
            name, size, obj = pending, int(m2.group(2), 16), m2.group(3).strip()
            pending = None
        else:
            pending = None
            continue
        if out and size and not out.startswith(".ARM.attributes") and not out.startswith(".debug") \
                and not out.startswith(".comment"):
            result.append(InputSection(out, name, size, obj))
    return result


def archive_requesters(path: str | Path) -> dict[str, str]:
    """{archive member: the file whose reference pulled it in}, from the map's first part."""
    lines = Path(path).read_text().splitlines()
    req: dict[str, str] = {}
    try:
        i = lines.index("Archive member included to satisfy reference by file (symbol)") + 1
    except ValueError:
        return req
    member = None
    for line in lines[i:]:
        if line.startswith(("Discarded input sections", "Memory Configuration", "Allocating common")):
            break
        if not line.strip():
            continue
        if not line.startswith(" "):
            member = line.strip()
        elif member is not None:
            req[member] = line.strip().rsplit(" (", 1)[0]
            member = None
    return req


def root_requester(obj: str, req: dict[str, str]) -> str:
    """Follow member -> requester until a non-archive object (the one that needed it first)."""
    seen = set()
    while obj in req and obj not in seen:
        seen.add(obj)
        obj = req[obj]
    return obj


def kind_of(sec: InputSection) -> str:
    """text / rodata / data / bss, from the input section name (the output section lumps rodata into .text)."""
    n = sec.name
    if n.startswith(".rodata") or n.startswith(".ARM.exidx") or n.startswith(".ARM.extab"):
        return "rodata"
    if n.startswith(".data"):
        return "data"
    if n.startswith(".bss") or n == "COMMON":
        return "bss"
    if sec.out == ".isr_vector":
        return "rodata"
    return "text"


def sizes_by_group(sections: list[InputSection], group_of) -> dict[str, dict[str, int]]:
    """{group: {text, rodata, data, bss, flash, ram}}; flash = text + rodata + data, ram = data + bss."""
    acc: dict[str, dict[str, int]] = {}
    for s in sections:
        g = group_of(s.obj)
        if g is None:
            continue
        d = acc.setdefault(g, {"text": 0, "rodata": 0, "data": 0, "bss": 0})
        d[kind_of(s)] += s.size
    for d in acc.values():
        d["flash"] = d["text"] + d["rodata"] + d["data"]
        d["ram"] = d["data"] + d["bss"]
    return acc


# ---------------------------------------------------------------- call graph and stack

@dataclass
class Func:
    name: str
    frame: int | None = None        # bytes, None if unknown
    qualifier: str = ""              # static / dynamic / bounded / disasm / unknown
    callees: set[str] = field(default_factory=set)
    origin: str = ""                 # file the frame came from


_SU = re.compile(r"^(.*):(\d+):(\d+):(\S+)\t(\d+)\t(\S+)")


def read_su(paths: list[Path], funcs: dict[str, Func]) -> None:
    for p in paths:
        for line in p.read_text().splitlines():
            m = _SU.match(line)
            if not m:
                continue
            name, size, qual = m.group(4), int(m.group(5)), m.group(6)
            f = funcs.setdefault(name, Func(name))
            if f.frame is None or size > f.frame:
                f.frame, f.qualifier, f.origin = size, qual, p.name


_CI_NODE = re.compile(r'node:\s*\{\s*title:\s*"([^"]+)"\s*label:\s*"([^"]*)"')
_CI_EDGE = re.compile(r'edge:\s*\{\s*sourcename:\s*"([^"]+)"\s*targetname:\s*"([^"]+)"')
_CI_BYTES = re.compile(r"(\d+) bytes \((\w+)\)")


def read_ci(paths: list[Path], funcs: dict[str, Func]) -> None:
    for p in paths:
        text = p.read_text()
        for m in _CI_NODE.finditer(text):
            f = funcs.setdefault(m.group(1), Func(m.group(1)))
            b = _CI_BYTES.search(m.group(2))
            if b and (f.frame is None or int(b.group(1)) > f.frame):
                f.frame, f.qualifier, f.origin = int(b.group(1)), b.group(2), p.name
        for m in _CI_EDGE.finditer(text):
            funcs.setdefault(m.group(1), Func(m.group(1))).callees.add(m.group(2))
            funcs.setdefault(m.group(2), Func(m.group(2)))


_FN_START = re.compile(r"^([0-9a-f]+) <([^>]+)>:$")
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+(\S+)\s*(.*)$")
_REGLIST = re.compile(r"\{([^}]*)\}")


def _count_regs(reglist: str) -> int:
    n = 0
    for part in reglist.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            n += int(b.strip()[1:]) - int(a.strip()[1:]) + 1
        elif part:
            n += 1
    return n


def disasm_functions(elf: Path, objdump: str = "arm-none-eabi-objdump") -> dict[str, Func]:
    """Frame (prologue) and direct callees of every function in a linked image."""
    out = subprocess.run([objdump, "-d", "--no-show-raw-insn", str(elf)], check=True,
                         capture_output=True, text=True).stdout
    starts: dict[int, str] = {}
    body: dict[str, list[tuple[str, str]]] = {}
    cur = None
    for line in out.splitlines():
        m = _FN_START.match(line)
        if m:
            cur = m.group(2)
            starts[int(m.group(1), 16)] = cur
            body[cur] = []
            continue
        m = _INSN.match(line)
        if m and cur is not None:
            body[cur].append((m.group(2), m.group(3)))
    funcs: dict[str, Func] = {}
    for name, insns in body.items():
        # frame: every instruction that moves sp down, on any path (an upper bound when a
        # function pushes on two exclusive paths; libgcc helpers push once, at entry)
        f = Func(name, frame=0, qualifier="disasm", origin=elf.name)
        for op, args in insns:
            opb = op.split(".")[0]
            rl = _REGLIST.search(args)
            if opb == "push" or (opb == "stmdb" and args.startswith("sp!")):
                f.frame += 4 * _count_regs(rl.group(1))
            elif opb == "vpush" or (opb == "vstmdb" and args.startswith("sp!")):
                f.frame += (8 if rl.group(1).strip().startswith("d") else 4) * _count_regs(rl.group(1))
            elif opb in ("sub", "subw") and re.match(r"sp,\s*(sp,\s*)?#\d+", args):
                f.frame += int(re.search(r"#(\d+)", args).group(1))
            elif opb.startswith("str") and (m := re.search(r"\[sp,\s*#-(\d+)\]!", args)):
                f.frame += int(m.group(1))
            elif opb in ("mov", "add") and args.startswith("sp,") and "#" not in args:
                f.callees.add("__dynamic_sp")  # sp set from a register: not bounded here
            if opb in ("bl", "b", "blx"):
                t = re.match(r"([0-9a-f]+)\s+<([^>+]+)(\+0x[0-9a-f]+)?>", args)
                # a call, a tail call, or a jump into another function's body (libgcc shares code)
                if t and t.group(2) != name and t.group(2) in body:
                    f.callees.add(t.group(2))
            if opb == "blx" and re.match(r"r\d+|ip|lr", args):
                f.callees.add("__indirect_call")
        funcs[name] = f
    # aliases: objdump labels an address with one of its names (__addsf3 for __aeabi_fadd)
    nm = subprocess.run([objdump.replace("objdump", "nm"), str(elf)], check=True,
                        capture_output=True, text=True).stdout
    for line in nm.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1] in "tTwW":
            addr = int(parts[0], 16) & ~1
            if addr in starts and parts[2] not in funcs:
                funcs[parts[2]] = funcs[starts[addr]]
    return funcs


def worst_stack(entry: str, funcs: dict[str, Func], fallback: dict[str, Func]) -> tuple[int, list[tuple[str, int, str]]]:
    """Longest (frame-sum) path from `entry`; returns (bytes, [(function, frame, qualifier), ...]).

    A function without a .su/.ci frame takes its frame and callees from `fallback` (the
    disassembly). Recursion, indirect calls and dynamic frames have no static bound: raise.
    """
    memo: dict[str, tuple[int, list]] = {}
    active: set[str] = set()

    def visit(name: str) -> tuple[int, list]:
        if name in memo:
            return memo[name]
        if name == "__dynamic_sp":
            raise FootprintError(f"a function reachable from {entry} sets sp from a register: no static bound")
        if name == "__indirect_call":
            raise FootprintError(f"an indirect call is reachable from {entry}: no static stack bound")
        if name in active:
            raise FootprintError(f"recursion through {name}: no static stack bound")
        f = funcs.get(name)
        if f is None or f.frame is None:
            f = fallback.get(name)
            if f is None and name != entry and name.startswith("__"):
                # a helper the .ci graph names (gcc lists __aeabi_ldivmod beside __aeabi_uldivmod for a
                # 64-bit division it emits as the unsigned one) that the image does not contain: the image
                # linked, so no linked code calls it
                memo[name] = (0, [])
                return memo[name]
            if f is None:
                raise FootprintError(f"{name}: no .su frame and not in the linked image's disassembly")
        if f.qualifier == "dynamic":
            raise FootprintError(f"{name}: dynamic stack frame (alloca/VLA): no static bound")
        callees = set(f.callees)
        if f.qualifier != "disasm" and name in fallback:
            # the .ci graph of a compiled function lists its calls, but calls gcc emits late
            # (libgcc helpers, memcpy) show there too; keep the union with the disassembly.
            # (an `add sp, rN` there is the frame .su already counts: Thumb-1 big frames)
            callees |= {c for c in fallback[name].callees if c != "__dynamic_sp"}
        active.add(name)
        best, best_path = 0, []
        for c in sorted(callees):
            s, p = visit(c)
            if s > best:
                best, best_path = s, p
        active.discard(name)
        memo[name] = (f.frame + best, [(name, f.frame, f.qualifier)] + best_path)
        return memo[name]

    total, path = visit(entry)
    return total, path

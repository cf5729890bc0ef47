"""DRAM bytes a compiled program must move, summed kernel by kernel from its optimised HLO.

Each kernel (a fusion, a custom call such as a cuDNN convolution or a cuBLAS GEMM, a copy, a
standalone slice) reads its operands and writes its results once, and nothing stays in L2 from one
kernel to the next: the sum is what the program must move with the fusion XLA chose, a floor on the
kernels' real traffic only where a kernel re-reads, and independent of XLA's cost analysis (which
skips custom calls; their u8 scratch workspaces are left out). Slicing is counted by what it touches: an operand a fusion reads only through
(dynamic-)slices or gathers counts the slices, and a fusion ending in a dynamic-update-slice writes
the update, not the whole buffer it updates in place. Loops count their body `known_trip_count`
times. Bound = max(FLOPs / peak, bytes / bandwidth): a roofline takes the larger.
"""
from __future__ import annotations

import re

DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2, "s32": 4, "u32": 4,
               "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8, "c128": 16, "s4": 0.5, "u4": 0.5}
_SHAPE = re.compile(r"\b(pred|[suf]\d+|bf16|c64|c128|f8\w*)\[([\d,]*)\]")
_HEAD = re.compile(r"^(ENTRY )?%?([\w.\-]+) \(.*\) -> .* \{$")
_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = (.*?) ([\w\-]+)\((.*)$")
FREE = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "after-all", "partition-id",
        "replica-id", "opt-barrier", "while", "conditional", "call", "iota", "broadcast"}
SLICES = {"slice", "dynamic-slice", "gather"}


def shape_bytes(text: str) -> float:
    """Bytes of every array shape written in `text` (a tuple's elements summed; f8 types count 1)."""
    total = 0.0
    for dtype, dims in _SHAPE.findall(text):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        total += n * DTYPE_BYTES.get(dtype, 1)
    return total


def computations(hlo_text: str) -> tuple[dict, str]:
    """{name: [(instr name, result-shape text, opcode, rest of line)]} of the module, and the ENTRY's name."""
    comps, entry, cur = {}, None, None
    for line in hlo_text.splitlines():
        head = _HEAD.match(line)
        if head:
            cur = head.group(2)
            comps[cur] = []
            entry = cur if head.group(1) else entry
        elif line.startswith("}"):
            cur = None
        elif cur is not None:
            m = _INSTR.match(line)
            if m:
                comps[cur].append(m.groups())
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text: expected a compiled module's as_text()")
    return comps, entry


def _operands(rest: str) -> list[str]:
    """The %names inside an instruction's operand list (up to its closing parenthesis)."""
    depth, end = 1, len(rest)
    for i, c in enumerate(rest):
        depth += (c == "(") - (c == ")")
        if depth == 0:
            end = i
            break
    return re.findall(r"%([\w.\-]+)", rest[:end])


def _fusion_bytes(body: list, operand_bytes: list[float], result_bytes: float) -> float:
    """A fusion's traffic: each parameter read whole, or only through the slices that read it; the result
    written whole, or only the update where the fusion ends in a dynamic-update-slice."""
    sizes = {name: shape_bytes(shape) for name, shape, _, _ in body}
    params = {}
    for name, _, op, rest in body:
        if op == "parameter":
            params[name] = int(re.match(r"(\d+)\)", rest).group(1))
    users = {p: [] for p in params}
    for name, _, op, rest in body:
        for o in _operands(rest):
            if o in users:
                users[o].append((op, sizes[name]))
    total = 0.0
    for p, i in params.items():
        us = users[p]
        sliced = us and all(op in SLICES for op, _ in us)
        total += sum(b for _, b in us) if sliced else (operand_bytes[i] if i < len(operand_bytes) else sizes[p])
    root_op, root_rest = body[-1][2], body[-1][3]
    if root_op == "dynamic-update-slice":
        upd = _operands(root_rest)[1]
        return total + sizes.get(upd, result_bytes)
    return total + result_bytes


def kernel_bytes(hlo_text: str) -> dict:
    """{"bytes": total per call, "kernels": count, "by_opcode": {opcode: bytes}} of a compiled module's text."""
    comps, entry = computations(hlo_text)
    by_op, count = {}, 0

    def walk(comp: str, times: float):
        nonlocal count
        sizes = {name: shape_bytes(shape) for name, shape, _, _ in comps[comp]}
        for name, shape, op, rest in comps[comp]:
            if op == "while":
                trips = re.search(r'"known_trip_count":\{"n":"(\d+)"', rest)
                walk(re.search(r"body=%?([\w.\-]+)", rest).group(1), times * (int(trips.group(1)) if trips else 1))
                continue
            if op in ("call", "conditional"):
                for target in re.findall(r"(?:to_apply|calls|branch_computations)=\{?%?([\w.\-, %]+)\}?", rest):
                    for t in re.findall(r"[\w.\-]+", target):
                        if t in comps:
                            walk(t, times)
                continue
            if op in FREE:
                continue
            ins = [sizes.get(o, 0.0) for o in _operands(rest)]
            # a custom call's (result, u8[n]) tuple: the u8 buffer is the library's scratch, not traffic
            out = shape_bytes(re.sub(r"u8\[[\d,]*\](\{[^}]*\})?", "", shape) if op == "custom-call" and shape.startswith("(")
                              else shape)
            if op == "fusion":
                called = re.search(r"calls=%?([\w.\-]+)", rest).group(1)
                b = _fusion_bytes(comps[called], ins, out)
            elif op in SLICES:
                b = 2 * out
            elif op == "dynamic-update-slice":
                b = 2 * ins[1]
            else:
                b = sum(ins) + out
            by_op[op] = by_op.get(op, 0.0) + b * times
            count += times
    walk(entry, 1.0)
    return {"bytes": sum(by_op.values()), "kernels": count,
            "by_opcode": dict(sorted(by_op.items(), key=lambda kv: -kv[1]))}


def roofline_ms(flops: float, bytes_moved: float, peak_flops: float, bandwidth: float) -> dict:
    """The step's lower bound: the larger of compute time and memory time (ms), and which one binds."""
    compute, memory = 1e3 * flops / peak_flops, 1e3 * bytes_moved / bandwidth
    return {"compute_ms": compute, "memory_ms": memory, "bound_ms": max(compute, memory),
            "bound_by": "memory" if memory > compute else "compute"}

"""Profiler-trace bookkeeping: device time of each kernel summed by the source file of its HLO op.

Reads a compiled module's HLO text (its metadata names the Python source of every op: MJX's
collision_*.py, solver.py, smooth.py, constraint.py, ptejax's control.py, ...) and the kernel events
of a JAX profiler trace (xplane), and sums device time per source file, category and op; the busy
fraction (union of kernel intervals / wall time) says whether the card is working or waiting.
`by_scope` sums the same events by the `jax.named_scope`s in each op's name (the train step's parts:
backbone, encoder, decoder, ...; and inside them attention, group_norm, ...), forward and backward apart.
"""
from __future__ import annotations

import collections
import gzip
import json
import os
import pathlib
import re

import numpy as np

_META = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}")


def _table(hlo_text: str, title: str) -> dict[int, str]:
    """One of the compiled module's tables (FileNames, FileLocations, StackFrames): id -> text."""
    i = hlo_text.find("\n" + title + "\n")
    out = {}
    for line in hlo_text[i + len(title) + 2:].splitlines() if i >= 0 else []:
        head, _, rest = line.partition(" ")
        if not head.isdigit():
            break
        out[int(head)] = rest
    return out


def hlo_sources(hlo_text: str) -> dict[str, tuple[str, str]]:
    """HLO instruction name -> (innermost source file basename, op_name) from the compiled module's metadata."""
    files = {k: os.path.basename(v.strip('"')) for k, v in _table(hlo_text, "FileNames").items()}
    field = lambda text, name: int(re.search(name + r"=(\d+)", text).group(1))
    loc_file = {k: files.get(field(v, "file_name_id"), "?") for k, v in _table(hlo_text, "FileLocations").items()}
    frame_file = {k: loc_file.get(field(v, "file_location_id"), "?") for k, v in _table(hlo_text, "StackFrames").items()}
    out = {}
    for line in hlo_text.splitlines():
        m = _META.match(line)
        if m:
            op = re.search(r'op_name="([^"]*)"', m.group(2))
            frame = re.search(r"stack_frame_id=(\d+)", m.group(2))
            src = re.search(r'source_file="([^"]*)"', m.group(2))
            src = os.path.basename(src.group(1)) if src else frame_file.get(int(frame.group(1)), "?") if frame else "?"
            out[m.group(1)] = (src, op.group(1) if op else "?")
    return out


def category(src: str) -> str:
    """A readable bucket for a source file: MJX's modules are prefixed, its collision files pooled."""
    if src.startswith("collision"):
        return "mjx collision"
    if src in ("solver.py", "constraint.py", "smooth.py", "forward.py", "passive.py", "sensor.py"):
        return f"mjx {src[:-3]}"
    return src[:-3] if src.endswith(".py") else src


def device_events(xplane: str) -> list:
    """(name, start_ns, dur_ns, stats) of every kernel on the GPU's streams (on a CPU: XLA's thunks)."""
    from jax._src.lib import _profile_data
    planes = list(_profile_data.ProfileData.from_file(xplane).planes)
    gpu = [p for p in planes if p.name.startswith("/device:GPU")]
    if gpu:
        return [(e.name, e.start_ns, e.duration_ns, dict(e.stats))
                for p in gpu for ln in p.lines if ln.name.startswith("Stream") for e in ln.events]
    cpu = [ln for p in planes if p.name == "/host:CPU" for ln in p.lines if ln.name.startswith("tf_XLA")]
    evs = [(e.name, e.start_ns, e.duration_ns, dict(e.stats)) for ln in cpu for e in ln.events]
    return [e for e in evs if "hlo_op" in e[3]]


def busy_ns(intervals: list[tuple[float, float]]) -> float:
    """Length of the union of [start, end) intervals."""
    total, end = 0.0, -np.inf
    for s, e in sorted(intervals):
        if e > end:
            total += e - max(s, end)
            end = e
    return total


def summarize(events, sources: dict, wall_s: float, ctrl_steps: int) -> dict:
    """Sum kernel time by category and op; count copies."""
    by_cat, by_op, n_by_cat = collections.Counter(), collections.Counter(), collections.Counter()
    copies = collections.Counter()
    intervals, n = [], 0
    for name, start, dur, stats in events:
        intervals.append((start, start + dur))
        if "memcpy" in name.lower() or "memset" in name.lower():
            copies[name.split(" ")[0]] += 1
            by_cat["copies"] += dur
            continue
        op = str(stats.get("hlo_op", name))
        if op.split(".")[0] in ("while", "conditional", "call"):  # CPU thunks that contain others
            continue
        n += 1
        cat = category(sources.get(op, ("?", "?"))[0])
        by_cat[cat] += dur
        n_by_cat[cat] += 1
        by_op[f"{op} [{cat}]"] += dur
    kernel_ns = sum(by_cat.values())
    per_step = lambda ns: ns / 1e3 / ctrl_steps  # us per batched control step
    return {"wall_s": wall_s, "ctrl_steps": ctrl_steps, "wall_us_per_ctrl_step": wall_s * 1e6 / ctrl_steps,
            "kernels": n, "kernels_per_ctrl_step": n / ctrl_steps,
            "busy_fraction": busy_ns(intervals) / 1e9 / wall_s, "kernel_s": kernel_ns / 1e9,
            "copies": dict(copies), "copies_per_ctrl_step": sum(copies.values()) / ctrl_steps,
            "by_category_us_per_ctrl_step": {k: per_step(v) for k, v in by_cat.most_common()},
            "kernels_by_category_per_ctrl_step": {k: v / ctrl_steps for k, v in n_by_cat.most_common()},
            "top_ops_us_per_ctrl_step": {k: per_step(v) for k, v in by_op.most_common(40)}}


# A GPU kernel named after its fusion: "input_add_transpose_fusion_6" is HLO's input_add_transpose_fusion.6
# (events inside a CUDA-graph command buffer may carry no hlo_op of their own).
KERNEL_SUFFIX = re.compile(r"_(\d+)$")
TRANSFORMS = re.compile(r"^(?:\w+\()+|\)+$")  # jvp(vmap(encoder)) -> encoder


def scope_path(op_name: str) -> tuple[bool, tuple[str, ...]]:
    """(backward?, the named scopes of an op, outer first), transform wrappers and jit frames removed."""
    names = [TRANSFORMS.sub("", part) for part in op_name.split("/")[:-1] if not part.startswith("jit(")]
    return "transpose(" in op_name, tuple(n for n in names if n)


def kernel_kind(name: str) -> str:
    """A GPU kernel's kind from its name: attention (fused), conv (cuDNN), gemm, copy, or fusion."""
    low = name.lower()
    if "sdpa" in low or "fmha" in low or "flash" in low or "dot_do_o" in low:
        return "attention"
    if "fprop" in low or "dgrad" in low or "wgrad" in low or "conv" in low:
        return "conv"
    if "gemm" in low or "nvjet" in low or "cublas" in low or low.startswith(("cutlass", "sm90_xmma", "ampere")):
        return "gemm"
    if "memcpy" in low or "memset" in low:
        return "copy"
    return "fusion"


def by_scope(events, sources: dict, parts: tuple, kinds: tuple, steps: int) -> dict:
    """Device ms per step by "fwd|bwd part/kind" (the outermost scope among parts, the innermost among kinds;
    "other" where none), by part alone and by kernel kind, with the kernel count and the busy fraction of
    the kernels' span (first start to last end); unmatched_top: the longest kernels no HLO op was found for;
    top_kernels: the longest kernels by name, with the op name (its scopes) of the last of each."""
    cell, part_ms, kind_ms, unnamed, top = (collections.Counter() for _ in range(5))
    where = {}
    intervals, n = [], 0
    for name, start, dur, stats in events:
        op = str(stats.get("hlo_op", name))
        if op.split(".")[0] in ("while", "conditional", "call"):  # CPU thunks that contain others
            continue
        intervals.append((start, start + dur))
        n += 1
        op = next((o for o in (op, name, KERNEL_SUFFIX.sub(r".\1", name)) if o in sources), op)
        if op not in sources:
            unnamed[f"{name[:80]} (hlo_op {str(stats.get('hlo_op', '-'))[:40]})"] += dur / 1e6 / steps
        back, path = scope_path(sources.get(op, ("?", ""))[1])
        part = next((s for s in path if s in parts), "other")
        kind = next((s for s in reversed(path) if s in kinds), "other")
        ms = dur / 1e6 / steps
        top[name[:80]] += ms
        where[name[:80]] = sources.get(op, ("?", ""))[1][-160:]
        cell[f"{'bwd' if back else 'fwd'} {part}/{kind}"] += ms
        part_ms[part] += ms
        kind_ms[kernel_kind(name)] += ms
    rounded = lambda c: {k: round(v, 4) for k, v in c.most_common()}
    span = max(e for _, e in intervals) - min(s for s, _ in intervals) if intervals else float("nan")
    return {"steps": steps, "kernels_per_step": n / steps, "kernel_ms_per_step": sum(part_ms.values()),
            "span_ms_per_step": span / 1e6 / steps, "busy_fraction": busy_ns(intervals) / span,
            "by_part": rounded(part_ms), "by_kernel_kind": rounded(kind_ms), "by_scope": rounded(cell),
            "unmatched_top": rounded(collections.Counter(dict(unnamed.most_common(12)))),
            "top_kernels": [(k, round(v, 4), where[k]) for k, v in top.most_common(40)]}


def top_ops(trace_dir, n=25) -> list:
    """[(op name, total ms)] of the n longest device ops in a perfetto trace."""
    files = sorted(pathlib.Path(trace_dir).glob("**/*.trace.json.gz"))
    if not files:
        return []
    events = json.load(gzip.open(files[-1]))
    events = events["traceEvents"] if isinstance(events, dict) else events
    procs = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    device = {p for p, name in procs.items() if "device" in name.lower() or "gpu" in name.lower()}
    total = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and (not device or e["pid"] in device):
            total[e["name"]] += e.get("dur", 0) / 1e3
    return [(name, round(ms, 3)) for name, ms in total.most_common(n)]


PARTS = ("sample", "cvae", "backbone", "estimator", "encoder", "decoder", "adamw")  # act's, train's named scopes
KINDS = ("conv", "group_norm", "attention", "mlp", "layer_norm", "dropout")


def trace_by_scope(trace_dir, hlo_text: str, steps: int) -> dict:
    """Device time per step of the traced calls by the model's named scopes (profiling.by_scope)."""
    xplanes = sorted(pathlib.Path(trace_dir).glob("**/*.xplane.pb"))
    if not xplanes:
        return {}
    return by_scope(device_events(str(xplanes[-1])), hlo_sources(hlo_text), PARTS, KINDS, steps)

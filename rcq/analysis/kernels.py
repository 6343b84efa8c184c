"""What a compiled kernel holds: operation and memory-gather counts.

Used to show that options a scene does not use cost nothing: the kernel of a
render is captured with Dr.Jit's kernel history and its IR inspected.
"""

from __future__ import annotations

import re

import drjit as dr


def profile(fn) -> list[dict]:
    """Run ``fn`` (which must evaluate its result) and describe its JIT kernels.

    Each entry: ``operation_count`` (Dr.Jit's IR operations), ``gathers``
    (memory gathers in the generated IR: texture and table lookups),
    ``int64_muls`` (64-bit integer multiplies: fixed-point compositing's
    exact products), ``hash``.
    """
    dr.kernel_history()  # clear
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    out = []
    for entry in hist:
        ir = entry.get("ir", "") or ""
        if not isinstance(ir, str):
            ir = ir.getvalue() if hasattr(ir, "getvalue") else str(ir)
        out.append({
            "operation_count": int(entry.get("operation_count", 0)),
            "gathers": len(re.findall(r"gather", ir)),
            # 64-bit integer multiplies: the fixed-point buffer's exact products
            "int64_muls": len(re.findall(r"= mul (?:nuw |nsw )*<\d+ x i64>", ir)),
            "hash": entry.get("hash"),
            "ir_chars": len(ir),
        })
    return out


def largest(fn) -> dict:
    """The profile of the largest kernel ``fn`` launches (the render's)."""
    kernels = profile(fn)
    if not kernels:
        raise RuntimeError("no JIT kernel was launched (was the kernel cached and skipped?)")
    return max(kernels, key=lambda k: k["operation_count"])

"""The march loop's machine code: a Dr.Jit kernel's LLVM IR compiled to x86 assembly, its loop counted.

Takes IR files written by ``benchmarks/tf_eval.py --dump DIR`` (Dr.Jit's kernel history), compiles each with
LLVM 19 (the version this Dr.Jit runs, ``dr.detail.llvm_version()``) through the LLVM-C API at -O3 for the
IR's own target features, finds the march's loop (the single-block loop with the most FMAs) and reports its
instruction mix: instructions, stack references (spills and reloads), gathers, masked moves (selects), and,
where ``llvm-mca`` is found, its simulated cycles per iteration (an Ice Lake server model, every load an L1
hit: a ranking, not a time).

    python benchmarks/kernel_asm.py DIR/now.ll DIR/literal.ll ... [--libllvm PATH] [--mca PATH] [--json out.json]
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import os
import re
import shutil
import subprocess
import sys

from common import save_json


def compile_ir(lib: str, src: str, out: str, cpu: str = "sapphirerapids") -> None:
    """``src`` (LLVM IR text) to assembly in ``out`` with the LLVM-C library ``lib`` (-O3, the IR's own target
    features, tuned for ``cpu``, written over the IR's own ``target-cpu``: its scheduling model and, e.g., whether
    masked gathers become ``vpgatherdd``)."""
    L = ctypes.CDLL(lib)
    vp, cp = ctypes.c_void_p, ctypes.c_char_p
    for f in ("LLVMInitializeX86TargetInfo", "LLVMInitializeX86Target", "LLVMInitializeX86TargetMC",
              "LLVMInitializeX86AsmPrinter", "LLVMInitializeX86AsmParser"):
        getattr(L, f)()
    L.LLVMContextCreate.restype = vp
    L.LLVMCreateMemoryBufferWithMemoryRangeCopy.restype = vp
    L.LLVMCreateMemoryBufferWithMemoryRangeCopy.argtypes = [cp, ctypes.c_size_t, cp]
    L.LLVMParseIRInContext.argtypes = [vp, vp, ctypes.POINTER(vp), ctypes.POINTER(cp)]
    L.LLVMGetTargetFromTriple.argtypes = [cp, ctypes.POINTER(vp), ctypes.POINTER(cp)]
    L.LLVMCreateTargetMachine.restype = vp
    L.LLVMCreateTargetMachine.argtypes = [vp, cp, cp, cp, ctypes.c_int, ctypes.c_int, ctypes.c_int]
    L.LLVMTargetMachineEmitToFile.argtypes = [vp, vp, cp, ctypes.c_int, ctypes.POINTER(cp)]
    L.LLVMCreatePassBuilderOptions.restype = vp
    L.LLVMRunPasses.argtypes = [vp, cp, vp, vp]
    L.LLVMSetTarget.argtypes = [vp, cp]
    text = open(src, "rb").read()
    if cpu:  # (the functions' own attribute decides over the target machine's CPU)
        text = re.sub(rb'"target-cpu"="[^"]*"', b'"target-cpu"="' + cpu.encode() + b'"', text)
    ctx = L.LLVMContextCreate()
    buf = L.LLVMCreateMemoryBufferWithMemoryRangeCopy(text, len(text), b"ir")
    mod, err = vp(), cp()
    if L.LLVMParseIRInContext(ctx, buf, ctypes.byref(mod), ctypes.byref(err)):
        raise RuntimeError(f"{src}: the IR does not parse: {err.value.decode()}")
    triple = b"x86_64-unknown-linux-gnu"
    L.LLVMSetTarget(mod, triple)
    target = vp()
    if L.LLVMGetTargetFromTriple(triple, ctypes.byref(target), ctypes.byref(err)):
        raise RuntimeError(err.value.decode())
    m = re.search(rb'"target-features"="([^"]*)"', text)
    tm = L.LLVMCreateTargetMachine(target, triple, cpu.encode(), m.group(1) if m else b"", 3, 0, 0)
    L.LLVMRunPasses(mod, b"default<O3>", tm, L.LLVMCreatePassBuilderOptions())
    if L.LLVMTargetMachineEmitToFile(tm, mod, out.encode(), 0, ctypes.byref(err)):
        raise RuntimeError(err.value.decode())


def _loops(asm: str, single_block: bool):
    """The instructions of each loop (a backward jump's target to the jump), in the assembly's order: those of a
    single block only, or with the blocks inside them too."""
    lines = asm.split("\n")
    labels = {line[:-1]: i for i, line in enumerate(lines) if re.match(r"^\.LBB\S+:$", line)}
    for i, line in enumerate(lines):
        m = re.match(r"\s+j\w+\s+(\.LBB\S+)", line)
        if m and labels.get(m.group(1), i) < i:
            seg = lines[labels[m.group(1)] + 1:i + 1]
            if single_block and any(re.match(r"^\.LBB", x) for x in seg):
                continue
            yield [x.strip() for x in seg if x.startswith("\t") and not x.strip().startswith((".", "#"))]


def _fmas(body: list[str]) -> int:
    return sum("vfmadd" in x or "vfnmadd" in x or "vfmsub" in x for x in body)


def single_block_loops(asm: str, least: int = 30) -> list[list[str]]:
    """The instructions of every single-block loop of at least ``least`` instructions, in the assembly's
    order (the march kernel: the block walk's loop, then the march's)."""
    return [body for body in _loops(asm, True) if len(body) >= least]


def march_loop(asm: str) -> list[str]:
    """The instructions of the single-block loop with the most FMAs (the march's symbolic loop)."""
    loops = list(_loops(asm, True))
    if not loops:
        raise RuntimeError("no loop found in the assembly")
    return max(loops, key=_fmas)


def march_region(asm: str) -> list[str]:
    """The instructions between a backward jump's target and the jump, blocks inside included, of the loop with the
    most FMAs (the fewest instructions among equals): the march's loop where it is not a single block (scalarised
    gathers branch per lane, as LLVM writes them for ``znver3``)."""
    loops = list(_loops(asm, False))
    if not loops:
        raise RuntimeError("no loop found in the assembly")
    return max(loops, key=lambda body: (_fmas(body), -len(body)))


def counts(body: list[str]) -> dict:
    ops = collections.Counter(x.split()[0] for x in body)
    return {
        "instructions": len(body),
        "stack_refs": sum("(%rsp)" in x for x in body),
        "stack_stores": sum(bool(re.search(r",\s*-?\d*\(%rsp\)$", x)) for x in body),
        "gathers": sum(v for k, v in ops.items() if "gather" in k),
        "masked_moves": sum(x.startswith(("vmovaps", "vmovups")) and "{%k" in x for x in body),
        "fma": sum(v for k, v in ops.items() if re.match(r"vf(n?)m(add|sub)", k)),
        "min_max": ops["vminps"] + ops["vmaxps"],
    }


def mca(tool: str, body: list[str], path: str) -> float | None:
    """llvm-mca's simulated cycles per iteration of the loop (100 iterations)."""
    with open(path, "w") as fh:
        fh.write("\n".join(body[:-1]) + "\n")  # (the loop's closing jump left out)
    out = subprocess.run([tool, "-mcpu=icelake-server", "-iterations=100", path], capture_output=True, text=True)
    m = re.search(r"Total Cycles:\s+(\d+)", out.stdout)
    return int(m.group(1)) / 100 if m else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("ir", nargs="+", help="LLVM IR files (tf_eval.py --dump)")
    ap.add_argument("--libllvm", default="/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
    ap.add_argument("--mca", default=shutil.which("llvm-mca") or "/usr/lib/llvm-14/bin/llvm-mca")
    ap.add_argument("--cpu", default="sapphirerapids", help="LLVM's CPU to tune for (e.g. znver3, skylake)")
    ap.add_argument("--region", action="store_true",
                    help="count the march's whole loop, inner blocks included (a loop of more than one block)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not os.path.exists(args.libllvm):
        sys.exit(f"--libllvm {args.libllvm!r}: no such library (the LLVM-C shared library, e.g. libLLVM-19.so)")
    result = {}
    for src in args.ir:
        out = os.path.splitext(src)[0] + ".s"
        compile_ir(args.libllvm, src, out, args.cpu)
        body = (march_region if args.region else march_loop)(open(out).read())
        c = counts(body)
        if args.mca and os.path.exists(args.mca):
            c["mca_cycles_per_iteration"] = mca(args.mca, body, os.path.splitext(src)[0] + ".loop.s")
        c["loops"] = [{"instructions": len(b), "gathers": sum("gather" in x for x in b),
                       "stack_refs": sum("(%rsp)" in x for x in b)} for b in single_block_loops(open(out).read())]
        result[os.path.basename(src)] = c
        print(os.path.basename(src), ", ".join(f"{k} {v}" for k, v in c.items()))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

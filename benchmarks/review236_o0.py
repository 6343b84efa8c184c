"""What LLVM's pass pipeline costs in a kernel's build (review236): Dr.Jit 1.5 runs ``default<O2>`` on every kernel.

    # 1. the IR of every kernel a test file builds (a fresh cache, so that every kernel is built):
    cd <checkout> && DRJIT_CACHE_DIR=$(mktemp -d)/cache PYTHONPATH=.:benchmarks \
        python -m pytest -q -p no:cacheprovider -p review236_o0 tests/march/test_extent.py  # RCQ_IR_DUMP=DIR
    # 2. build them all as Dr.Jit does (pipeline, then object code at LLVMCodeGenLevelAggressive, PIC, small
    #    code model; loop unrolling and vectorisation off), one pipeline per process, alternated:
    python benchmarks/review236_o0.py DIR "default<O2>"; python benchmarks/review236_o0.py DIR "default<O0>"

Prints this thread's CPU seconds for parsing, the pipeline and code generation, summed over the kernels (thread
CPU, so that a loaded machine's waiting is not counted; its shared cores still slow each second).
"""

from __future__ import annotations

import ctypes as C
import glob
import os
import sys
import time

LIB = os.environ.get("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")


def pytest_configure(config):  # (as a pytest plugin: step 1)
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)


_N = [0]


def pytest_runtest_teardown(item):
    import drjit as dr

    out = os.environ.get("RCQ_IR_DUMP", "review236_ir")
    os.makedirs(out, exist_ok=True)
    for k in dr.kernel_history():
        if k.get("type") == dr.KernelType.JIT and not k.get("cache_hit"):
            _N[0] += 1
            ir = k["ir"].getvalue() if hasattr(k.get("ir"), "getvalue") else str(k.get("ir", ""))
            with open(os.path.join(out, f"{_N[0]:05d}.ll"), "w", encoding="utf-8") as f:
                f.write(ir)


def build(folder: str, pipeline: str) -> tuple[int, float, float, float]:
    L = C.CDLL(LIB)
    for f in ("LLVMInitializeX86TargetInfo", "LLVMInitializeX86Target", "LLVMInitializeX86TargetMC",
              "LLVMInitializeX86AsmPrinter"):
        getattr(L, f)()
    vp = C.c_void_p
    for name, res in (("LLVMGetDefaultTargetTriple", C.c_char_p), ("LLVMGetHostCPUName", C.c_char_p),
                      ("LLVMGetHostCPUFeatures", C.c_char_p), ("LLVMContextCreate", vp),
                      ("LLVMCreateMemoryBufferWithMemoryRangeCopy", vp), ("LLVMCreateTargetMachine", vp),
                      ("LLVMCreatePassBuilderOptions", vp), ("LLVMRunPasses", vp)):
        getattr(L, name).restype = res
    triple, cpu, features = L.LLVMGetDefaultTargetTriple(), L.LLVMGetHostCPUName(), L.LLVMGetHostCPUFeatures()
    target, err = vp(), C.c_char_p()
    if L.LLVMGetTargetFromTriple(triple, C.byref(target), C.byref(err)):
        raise RuntimeError(err.value)
    tm = vp(L.LLVMCreateTargetMachine(target, triple, cpu, features, 3, 2, 3))  # Aggressive, PIC, small
    ctx = vp(L.LLVMContextCreate())
    files = sorted(glob.glob(os.path.join(folder, "*.ll")))
    parse = passes = codegen = 0.0
    for fn in files:
        ir = open(fn, "rb").read()
        t0 = time.thread_time()
        buf = vp(L.LLVMCreateMemoryBufferWithMemoryRangeCopy(ir, len(ir), b"k"))
        mod = vp()
        if L.LLVMParseIRInContext(ctx, buf, C.byref(mod), C.byref(err)):
            raise RuntimeError(f"{fn}: {err.value}")
        t1 = time.thread_time()
        pb = vp(L.LLVMCreatePassBuilderOptions())
        L.LLVMPassBuilderOptionsSetLoopUnrolling(pb, 0)
        L.LLVMPassBuilderOptionsSetLoopVectorization(pb, 0)
        L.LLVMPassBuilderOptionsSetSLPVectorization(pb, 0)
        if L.LLVMRunPasses(mod, pipeline.encode(), tm, pb):
            raise RuntimeError(f"{fn}: the pipeline failed")
        L.LLVMDisposePassBuilderOptions(pb)
        t2 = time.thread_time()
        obj = vp()
        if L.LLVMTargetMachineEmitToMemoryBuffer(tm, mod, 1, C.byref(err), C.byref(obj)):
            raise RuntimeError(f"{fn}: {err.value}")
        t3 = time.thread_time()
        L.LLVMDisposeMemoryBuffer(obj)
        L.LLVMDisposeModule(mod)
        parse, passes, codegen = parse + t1 - t0, passes + t2 - t1, codegen + t3 - t2
    return len(files), parse, passes, codegen


if __name__ == "__main__":
    n, parse, passes, codegen = build(sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else "default<O2>")
    load = open("/proc/loadavg").read().split()[0]
    print(f"{sys.argv[2] if len(sys.argv) > 2 else 'default<O2>'}: {n} kernels, parse {parse:.2f} s, pipeline "
          f"{passes:.2f} s, codegen {codegen:.2f} s, total {parse + passes + codegen:.2f} s (thread CPU; load {load})")

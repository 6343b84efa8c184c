"""AVX2's 16 vector registers against the march loop's state (issue 19, found in session 33, measured in session 34).

Takes the march kernels' LLVM IR as Dr.Jit wrote it on this machine (``review274_body.py --dump DIR``: rcq's march,
the lookup-only trilinear loop and the plain Dr.Jit march, issue 19's two yardsticks) and compiles each, at -O3
through LLVM 19's C API (``kernel_asm.compile_ir``), three ways: as written for AVX2 and tuned for ``znver3``
(Zen 3: LLVM scalarises the masked gathers), for AVX2 tuned for ``skylake`` (``vpgatherdd``), and with AVX-512VL
added (``skylake-avx512``: the same 8-lane code, but 32 vector registers). For the loop with most FMAs
(``kernel_asm.march_region``: inner blocks included) it counts instructions, stack references (spills and
reloads) and gathers. The difference between the last two is what 16 registers cost in spills alone.

    python benchmarks/register_pressure.py DIR [--libllvm PATH] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import re

from common import save_json
from kernel_asm import compile_ir, counts, march_region

KERNELS = ("rcq_default", "lookup_only", "plain_march")
#: (name, LLVM CPU, features added to the IR's own)
TARGETS = (("avx2, znver3", "znver3", ""), ("avx2, skylake", "skylake", ""),
           ("avx2 + avx512vl (32 registers), skylake-avx512", "skylake-avx512",
            ",+avx512f,+avx512vl,+avx512dq,+avx512bw,+evex512"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dir", help="review274_body.py --dump's folder")
    ap.add_argument("--libllvm", default="/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    rows = []
    for name in KERNELS:
        src = os.path.join(args.dir, f"{name}.ll")
        if not os.path.exists(src):
            raise SystemExit(f"{src}: missing (write it with review274_body.py --dump {args.dir})")
        text = open(src).read()
        m = re.search(r'"target-features"="([^"]*)"', text)
        if m is None or "+avx512f" in m.group(1):
            raise SystemExit(f"{src}: not AVX2-only IR (its target-features: {m.group(1) if m else None})")
        for tag, cpu, extra in TARGETS:
            path = os.path.join(args.dir, f"{name}-{cpu}.ll")
            with open(path, "w") as fh:
                fh.write(text.replace(m.group(1), m.group(1) + extra))
            compile_ir(args.libllvm, path, path[:-3] + ".s", cpu)
            c = counts(march_region(open(path[:-3] + ".s").read()))
            row = {"kernel": name, "target": tag, **{k: c[k] for k in ("instructions", "stack_refs", "stack_stores",
                                                                        "gathers", "fma")}}
            rows.append(row)
            print(f"{name:12s} {tag:48s} instructions {c['instructions']:5d}  stack refs {c['stack_refs']:4d}  "
                  f"stores {c['stack_stores']:4d}  gathers {c['gathers']:3d}")
    save_json(args.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""review225: the replay's march loop in machine instructions per iteration, beside the forward render's.

``kernel_asm.py`` counts a single-block loop; the replay's loop is not one: Dr.Jit's ``Expand`` packet scatter-adds
walk the packet's 16 lanes one by one (``scatter_add_2xf32``: per lane a test of the mask, and where it is set a load,
an add and a store), so the loop body is a chain of blocks whose path depends on the flush's mask. This follows the
compiled loop's control flow (within the kernel's loop over its packets, the loop with the most FMAs: the march's) for
one iteration under a given 16-lane mask: a lane test (``test $imm`` of the mask moved to a register, ``bt``) goes the
way the mask says, a jump out of the loop is not taken, a ``kortest`` whose both ways stay in the loop (a
``dr.if_stmt`` branch) reads the same mask (zero: skipped). Counted: the instructions executed, the stack references,
the gathers, the lane tests; for the masks none (0) and all (0xFFFF), the mean over ``--masks`` random masks with
each lane set with probability ``--p``, and with ``--lanes`` the mean over the measured histogram; and llvm-mca's
simulated cycles of the executed path (an Ice Lake server model, every load an L1 hit: a ranking, not a time).
Instruction counts do not move with the machine's load; wall times here do by 2x. A lane is a ray, an iteration one
sample of each of the packet's 16 rays.

The kernels: Dr.Jit's kernel history (its LLVM IR) of a forward render and of a gradient (from the grid's fifth on:
review176's device slots), ``review176_ab.py``'s MNI grid-data case (TF mode) or ``--case box``
(``grad_cost_shaped.py``'s box: physical mode); the IR compiled with LLVM 19 at -O3 as ``kernel_asm.py`` does. A
variant ``NAME:SETTING=VALUE,...`` (``review193_ab.py``'s: a module global or class attribute by its dotted name)
dumps its replay under those settings.

``--lanes``: the histogram of the writing lanes per packet iteration measured on the first variant's gradient
(:func:`lane_histogram`), and the counts weighted by it.

    cd benchmarks && python review225_replay_asm.py [--case mni|box] [--lanes] [--p 0.3] [--dir DIR] [VARIANT ...]
"""

from __future__ import annotations

import argparse
import os
import random
import re
import shutil
import subprocess

from common import add_variant, gradient_timers, save_json
from kernel_asm import compile_ir

#: mnemonics that write the integer flags (the last one before a conditional jump decides it)
_FLAGS = re.compile(r"^(add|sub|and|or|xor|cmp|test|inc|dec|neg|shl|shr|sar|rol|ror|bt|kortest|ktest|adc|sbb|"
                    r"bsf|bsr|tzcnt|lzcnt|popcnt|ucomis|comis|vucomis|vcomis)")


def blocks_of(asm: str):
    """``(labels, blocks)``: the kernel function's basic blocks in layout order, each a list of instructions (a new
    block at each label and after each jump), and ``{label: block index}``."""
    blocks, labels, started = [[]], {}, False
    for line in asm.split("\n"):
        if re.match(r"^drjit_\w+:$", line):
            started = True
            continue
        if not started:
            continue
        if line.startswith(".Lfunc_end"):
            break
        m = re.match(r"^(\.LBB\S+):", line)
        if m:
            if blocks[-1]:
                blocks.append([])
            labels[m.group(1)] = len(blocks) - 1
            continue
        s = line.strip()
        if line.startswith("\t") and s and not s.startswith((".", "#")):
            blocks[-1].append(s)
            if s.startswith("j"):
                blocks.append([])
    return labels, blocks


def successors(labels, blocks):
    """Per block, its successors (a jump's target, then the fall-through where there is one)."""
    out = []
    for i, b in enumerate(blocks):
        last = b[-1] if b else ""
        m = re.match(r"^j(\w+)\s+(\.LBB\S+)", last)
        nxt = [i + 1] if i + 1 < len(blocks) else []
        if m and m.group(1) == "mp":
            out.append([labels[m.group(2)]])
        elif m:
            out.append([labels[m.group(2)]] + nxt)
        elif last.startswith("ret"):
            out.append([])
        else:
            out.append(nxt)
    return out


def sccs(succ):
    """Tarjan's strongly connected components (iterative), each a set of block indices."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]
    for root in range(len(succ)):
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            v, k = work.pop()
            if k == 0:
                index[v] = low[v] = counter[0]
                counter[0] += 1
                stack.append(v)
                on.add(v)
            if k < len(succ[v]):
                work.append((v, k + 1))
                w = succ[v][k]
                if w not in index:
                    work.append((w, 0))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            for w in succ[v]:
                if w in on:
                    low[v] = min(low[v], low[w])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                out.append(comp)
    return out


def _fmas(block) -> int:
    return sum(bool(re.match(r"vf(n?)m(add|sub)", x)) for x in block)


def _loops(succ, nodes):
    """The loop components (more than one block, or a block jumping to itself) among ``nodes``, each with its header
    (the block a block outside it jumps into; the first in layout order if several)."""
    sub = [[w for w in s if w in nodes] if v in nodes else [] for v, s in enumerate(succ)]
    out = []
    for c in sccs(sub):
        if c <= nodes and (len(c) > 1 or any(v in sub[v] for v in c)):
            entries = sorted(w for v in range(len(succ)) if v not in c for w in succ[v] if w in c)
            out.append((c, entries[0] if entries else min(c)))
    return out


def march_component(blocks, succ):
    """The march's loop and its header: within the kernel's loop over its packets (the loop with the most FMAs, its
    back edges to its header cut), the loop with the most FMAs."""
    def fmas(c):
        return sum(_fmas(blocks[v]) for v in c)
    outer, head = max(_loops(succ, set(range(len(blocks)))), key=lambda x: fmas(x[0]))
    cut = [[w for w in s if not (v in outer and w == head)] for v, s in enumerate(succ)]
    inner = _loops(cut, outer - {head}) + [(c, h) for c, h in _loops(cut, outer) if head not in c]
    return max(inner, key=lambda x: fmas(x[0]))


def _flag_value(setter: str | None, mask: int):
    """``(zf, cf)`` of the last flag setter under the lane mask ``mask`` (None: not a lane test)."""
    if setter is None:
        return None
    m = re.match(r"^test([bwlq])\s+\$(-?\d+),", setter)
    if m:
        imm = int(m.group(2)) & {"b": 0xFF, "w": 0xFFFF, "l": 0xFFFFFFFF, "q": (1 << 64) - 1}[m.group(1)]
        return (mask & imm) == 0, False
    m = re.match(r"^bt[lwq]?\s+\$(\d+),", setter)
    if m:
        return None, bool((mask >> int(m.group(1))) & 1)
    if setter.startswith(("kortest", "ktest")):
        return mask == 0, False
    return None


def trace(blocks, succ, comp, header, mask: int, warn: list | None = None):
    """The instructions one iteration of the loop ``comp`` executes from ``header`` back to it under the lane mask
    ``mask`` (see the module docstring)."""
    out, v, setter = [], header, None
    for _ in range(100_000):
        for x in blocks[v]:
            out.append(x)
            if _FLAGS.match(x):
                setter = x
        last = blocks[v][-1] if blocks[v] else ""
        m = re.match(r"^j(\w+)\s+(\.LBB\S+)", last)
        inside = [w for w in succ[v] if w in comp]
        if not inside:
            raise RuntimeError("the loop's path left its component")
        if len(inside) == 1 or not m or m.group(1) == "mp":
            w = inside[0]
        else:
            cond, (taken, fall) = m.group(1), succ[v]
            flags = _flag_value(setter, mask)
            if flags is None:
                if warn is not None:
                    warn.append(f"{last}: decided by {setter!r}, taken as not taken")
                go = False
            else:
                zf, cf = flags
                go = {"e": zf, "z": zf, "ne": not zf, "nz": not zf, "b": cf, "c": cf, "ae": not cf,
                      "nb": not cf, "nc": not cf}.get(cond)
                if go is None or (zf is None and cond in ("e", "z", "ne", "nz")):
                    if warn is not None:
                        warn.append(f"{last}: condition {cond} after {setter!r}, taken as not taken")
                    go = False
            w = taken if go else fall
        if w == header:
            return out
        v = w
    raise RuntimeError("no way back to the loop's header")


def path_counts(path) -> dict:
    return {"instructions": len(path), "stack_refs": sum("(%rsp)" in x for x in path),
            "gathers": sum("gather" in x.split()[0] for x in path),
            "lane_tests": sum(bool(re.match(r"^test[bwlq]\s+\$|^bt[lwq]?\s+\$", x)) for x in path),
            "fma": sum(bool(re.match(r"vf(n?)m(add|sub)", x)) for x in path)}


def mca(tool, path, file) -> float | None:
    """llvm-mca's cycles per iteration of the executed path (jumps left out), 100 iterations."""
    if not tool or not os.path.exists(tool):
        return None
    with open(file, "w") as fh:
        fh.write("\n".join(x for x in path if not x.startswith("j")) + "\n")
    run = subprocess.run([tool, "-mcpu=icelake-server", "-iterations=100", file], capture_output=True, text=True)
    m = re.search(r"Total Cycles:\s+(\d+)", run.stdout)
    return int(m.group(1)) / 100 if m else None


def _mask(rng, n: int) -> int:
    """A 16-lane mask of ``n`` lanes drawn at random."""
    return sum(1 << i for i in rng.sample(range(16), n))


def loop_report(asm_file: str, p: float, masks: int, tool, hist=None, seed: int = 1) -> dict:
    """The loop's counts per iteration under the masks none, all, ``masks`` random ones of lanes set with probability
    ``p``, and (``hist``: the fraction of the iterations with n = 0 .. 16 writing lanes) the mean over that
    histogram (8 random masks of n lanes each)."""
    labels, blocks = blocks_of(open(asm_file).read())
    succ = successors(labels, blocks)
    comp, header = march_component(blocks, succ)
    warn = []
    none = trace(blocks, succ, comp, header, 0, warn)
    full = trace(blocks, succ, comp, header, 0xFFFF, warn)
    rng = random.Random(seed)
    drawn = [trace(blocks, succ, comp, header, sum(1 << i for i in range(16) if rng.random() < p))
             for _ in range(masks)]
    keys = list(path_counts(none))
    mean = {k: sum(path_counts(d)[k] for d in drawn) / masks for k in keys}
    base = os.path.splitext(asm_file)[0]
    out = {"blocks": len(comp), "none": path_counts(none), "all": path_counts(full), f"p={p}": mean,
           "static_instructions": sum(len(blocks[v]) for v in comp),
           "mca_none": mca(tool, none, base + ".none.s"), "mca_all": mca(tool, full, base + ".all.s"),
           "mca_p": mca(tool, drawn[0], base + ".p.s")}
    if hist is not None:
        per_n = []
        for n in range(17):
            paths = [trace(blocks, succ, comp, header, _mask(rng, n)) for _ in range(1 if n in (0, 16) else 8)]
            per_n.append({k: sum(path_counts(x)[k] for x in paths) / len(paths) for k in keys})
        out["measured"] = {k: sum(h * c[k] for h, c in zip(hist, per_n, strict=True)) for k in keys}
        out["per_writing_lanes"] = [c["instructions"] for c in per_n]
    out["warnings"] = sorted(set(warn))
    return out


def lane_histogram(grad, width: int, iterations: int = 4096):
    """The fraction of the replay's packet iterations (a packet of 16 rays, one iteration of the march, at least one
    lane active) with n = 0 .. 16 lanes whose packet flush writes, from one call of ``grad``: beside each flush (the
    compact one's mask, its slot's test included) a lane counts its iterations (``dr.scatter_inc``) and ORs its bit
    into its packet's word for that iteration, the written ones and the active ones apart. With
    :data:`rcq.march.adjoint.FLUSH_BRANCH` off (the flush then outside a branch: every active lane reaches it).
    Returns ``(histogram, mean active lanes, the writing lanes' fraction of the active)``."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq.march.adjoint as adj

    K = iterations
    cnt = dr.zeros(mi.UInt32, width)
    words, alive = dr.zeros(mi.UInt32, width // 16 * K), dr.zeros(mi.UInt32, width // 16 * K)
    real, branch = adj.Replay._flush, adj.FLUSH_BRANCH

    def probe(self, base, g, active):
        act = self._slots.slot_of(base, active)[2] if self._slots is not None else mi.Bool(active)
        r = dr.arange(mi.UInt32, width)
        k = dr.scatter_inc(cnt, r)
        idx = (r >> 4) * K + dr.minimum(k, K - 1)
        bit = mi.UInt32(1) << (r & 15)
        dr.scatter_reduce(dr.ReduceOp.Or, words, dr.select(act, bit, 0), idx, mode=dr.ReduceMode.Local)
        dr.scatter_reduce(dr.ReduceOp.Or, alive, bit, idx, mode=dr.ReduceMode.Local)
        return real(self, base, g, active)

    adj.Replay._flush, adj.FLUSH_BRANCH = probe, False
    try:
        grad()
    finally:
        adj.Replay._flush, adj.FLUSH_BRANCH = real, branch
    if int(np.array(cnt).max()) >= K:
        raise SystemExit(f"lane_histogram: a ray took more than {K} iterations")

    def bits(a):
        return np.unpackbits(np.array(a).view(np.uint8)).reshape(-1, 32).sum(axis=1)
    nw, na = bits(words), bits(alive)
    it = na > 0
    hist = (np.bincount(nw[it], minlength=17) / it.sum()).tolist()
    return hist, float(na[it].mean()), float(nw[it].sum() / na[it].sum())


def history_ir(fn):
    """The LLVM IR of each JIT kernel ``fn`` launches: ``[(operations, size, ir)]``."""
    import drjit as dr

    dr.kernel_history_clear()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    out = []
    for k in hist:
        ir = k.get("ir")
        ir = ir if ir is None or isinstance(ir, str) else ir.getvalue()
        out.append((int(k.get("operation_count", 0)), int(k.get("size", 0)), ir))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("variants", nargs="*", default=["base"])
    ap.add_argument("--case", choices=("mni", "box"), default="mni")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--p", type=float, default=0.3, help="each lane's probability of a write (the mean's masks)")
    ap.add_argument("--masks", type=int, default=200)
    ap.add_argument("--lanes", action="store_true", help="measure the writing lanes' histogram (the first variant's "
                    "gradient) and weight the counts by it")
    ap.add_argument("--dir", default="/tmp/review225")
    ap.add_argument("--libllvm", default="/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    ap.add_argument("--mca", default=shutil.which("llvm-mca") or "/usr/lib/llvm-14/bin/llvm-mca")
    ap.add_argument("--json", default=None)
    add_variant(ap)
    args = ap.parse_args(argv)
    if not os.path.exists(args.libllvm):
        raise SystemExit(f"--libllvm {args.libllvm!r}: no such library (the LLVM-C shared library of LLVM 19)")
    os.makedirs(args.dir, exist_ok=True)

    import review176_ab
    import review193_ab

    import rcq

    rcq.set_variant(args.variant)
    load = review193_ab.load_box if args.case == "box" else review176_ab.load
    result = {}
    forward_done = False
    for spec in args.variants:
        name, settings = review176_ab.parse(spec)
        scene, key = load(args.res, settings)
        fwd, grad = gradient_timers(scene, [key])
        grad = review193_ab.with_settings(grad, review176_ab.module_settings(settings))
        for _ in range(4):  # (the grid's first through AD, its second reads the marks back, the third compiles)
            grad()
        files = {}
        if args.lanes and "lanes" not in result:
            hist, active, share = lane_histogram(grad, args.res * args.res)
            result["lanes"] = {"histogram": hist, "active_lanes": active, "writing_fraction": share}
            print(f"{args.case}: packet iterations with n = 0 .. 16 writing lanes: "
                  + " ".join(f"{h:.3f}" for h in hist) + f"; active lanes {active:.2f} of 16, of which "
                  f"{100 * share:.1f} % write", flush=True)
        if not forward_done:
            fwd()
            big = max(history_ir(fwd), key=lambda k: k[0])
            files["forward"] = os.path.join(args.dir, f"{args.case}_forward.ll")
            open(files["forward"], "w").write(big[2])
            forward_done = True
        width = big[1]  # (the rays' kernels: the render with its marks first, the replay last)
        rays = [k for k in history_ir(grad) if k[1] == width and k[0] > 300]
        files[name] = os.path.join(args.dir, f"{args.case}_{name}_replay.ll")
        open(files[name], "w").write(rays[-1][2])
        for label, ll in files.items():
            s = os.path.splitext(ll)[0] + ".s"
            compile_ir(args.libllvm, ll, s)
            r = loop_report(s, args.p, args.masks, args.mca, result.get("lanes", {}).get("histogram"))
            r["ops"] = (big if label == "forward" else rays[-1])[0]
            result[label] = r
            mean = r[f"p={args.p}"]
            print(f"{args.case} {label:12s} ops {r['ops']:5d}, {r['blocks']:3d} blocks; per iteration: none "
                  f"{r['none']['instructions']}, all {r['all']['instructions']}, p={args.p} {mean['instructions']:.1f} "
                  f"(stack {mean['stack_refs']:.1f}, gathers {mean['gathers']:.0f}, lane tests "
                  f"{mean['lane_tests']:.0f}); mca cycles none {r['mca_none']}, all {r['mca_all']}, p {r['mca_p']}"
                  + (f"; measured lanes {r['measured']['instructions']:.1f} (gathers {r['measured']['gathers']:.2f})"
                     if "measured" in r else "")
                  + (f"; {len(r['warnings'])} undecided jumps" if r["warnings"] else ""), flush=True)
            for w in r["warnings"]:
                print("   ", w)
    if "forward" in result:
        f = result["forward"]["none"]["instructions"]
        for label, r in result.items():
            if label not in ("forward", "lanes"):
                print(f"{label}: the replay over the forward, instructions per iteration at p={args.p}: "
                      f"{r[f'p={args.p}']['instructions'] / f:.2f}"
                      + (f", with the measured lanes {r['measured']['instructions'] / f:.2f}"
                         if "measured" in r else ""))
    save_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

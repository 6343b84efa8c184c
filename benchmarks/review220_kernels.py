"""Which of a test file's kernels differ only by a literal: a pytest plugin (review220).

    cd <checkout> && HOME=$(mktemp -d) XDG_CACHE_HOME=~/.cache PYTHONPATH=.:benchmarks \
        python -m pytest -q -p no:cacheprovider -p review220_kernels tests/FILE.py

review210_compile_share's count (a fresh ``HOME``: an empty kernel cache, as on CI), and besides it each kernel
built is put in a *family*: its LLVM IR with the kernel's name and every numeric constant (``i32 7``, ``float
0x3ff0...``, ``<i32 0, i32 1, ...>``) replaced by a placeholder. Kernels of one family have the same structure;
what tells them apart is a literal (a grid's size, a film's, a bit count, a TF's value), which ``dr.opaque`` would
make one kernel. Per test: wall, this process's CPU seconds, compiling seconds, launches, kernels built, families
new to the file; per file (the terminal's summary): the same summed, and the families built more than once with
the constants that differ between their first two members. Rows go to ``$RCQ_KERNELS`` (default
``review220_kernels.tsv``). Under ``-n`` each worker writes ``<RCQ_KERNELS>.<worker>`` (its tests' start time too,
for the schedule's tail); kernels built by a test's subprocesses are not seen.
"""

from __future__ import annotations

import collections
import os
import re
import time

import pytest

_ROWS: list[tuple] = []
_FAMILIES: dict[str, dict] = {}  # file -> {family hash: [count, compile s, first IR, second IR, test]}
_ALL: dict[int, list] = {}  # family hash -> [kernels built, compile s, files] over the whole run
_T0 = time.time()

_NAME = re.compile(r"@drjit_[0-9a-f]+")
_CONST = re.compile(r"\b(i1|i8|i16|i32|i64|half|float|double) (-?[0-9]+|0x[0-9A-Fa-f]+|true|false)\b")
_ATTR = re.compile(r"^attributes #.*$", re.M)


def family(ir: str) -> str:
    """The IR with its name and numeric constants replaced (the structure a ``dr.opaque`` literal keeps)."""
    return _CONST.sub(r"\1 #", _ATTR.sub("", _NAME.sub("@k", ir)))


def constants(ir: str) -> list[str]:
    return [m.group(0) for m in _CONST.finditer(_ATTR.sub("", _NAME.sub("@k", ir)))]


def differing(a: str, b: str, most: int = 6) -> str:
    """The constants at which two kernels of one family differ (first ``most``), and the first IR line where
    they do (``$RCQ_KERNELS_LINES`` set: every such line)."""
    ca, cb = constants(a), constants(b)
    out = [f"{x} -> {y.split(' ')[1]}" for x, y in zip(ca, cb, strict=False) if x != y]
    la, lb = _NAME.sub("@k", a).splitlines(), _NAME.sub("@k", b).splitlines()
    lines = [f"{x.strip()}  |  {y.strip()}" for x, y in zip(la, lb, strict=False) if x != y]
    shown = lines if os.environ.get("RCQ_KERNELS_LINES") else lines[:1]
    return f"{len(out)} differ: " + ", ".join(out[:most]) + "".join(f"\n        {s[:300]}" for s in shown)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # (clears it)
    t0, c0, start = time.perf_counter(), time.process_time(), time.time() - _T0
    yield
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    jit = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    built = [k for k in jit if not k.get("cache_hit")]
    compiling = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in built) / 1e3  # ms -> s
    file = item.nodeid.split("::")[0]
    fams = _FAMILIES.setdefault(file, {})
    new = 0
    for k in built:
        ir = k["ir"].getvalue() if hasattr(k.get("ir"), "getvalue") else str(k.get("ir", ""))
        f = hash(family(ir))
        s = (k.get("codegen_time", 0.0) + k.get("backend_time", 0.0)) / 1e3
        if f not in fams:
            fams[f] = [0, 0.0, ir, None, item.nodeid]
            new += 1
        fams[f][0] += 1
        fams[f][1] += s
        a = _ALL.setdefault(f, [0, 0.0, set()])
        a[0] += 1
        a[1] += s
        a[2].add(file)
        if fams[f][0] == 2:
            fams[f][3] = ir
            if os.environ.get("RCQ_KERNELS_DUMP"):  # the pair's IR, to read what the constant is
                for tag, text in (("a", fams[f][2]), ("b", ir)):
                    with open(os.path.join(os.environ["RCQ_KERNELS_DUMP"], f"{abs(f)}.{tag}.ll"), "w") as out:
                        out.write(text)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "-")
    _ROWS.append((item.nodeid, worker, round(start, 2), round(wall, 3), round(cpu, 3), round(compiling, 3),
                  len(jit), len(built), new))


def _write(path):
    with open(path, "w", encoding="utf-8") as f:
        f.write("test\tworker\tstart_s\twall_s\tcpu_s\tcompiling_s\tlaunches\tbuilt\tnew_families\n")
        for row in _ROWS:
            f.write("\t".join(str(x) for x in row) + "\n")


def pytest_sessionfinish(session):
    path = os.environ.get("RCQ_KERNELS", "review220_kernels.tsv")
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker:
        _write(f"{path}.{worker}")


def pytest_terminal_summary(terminalreporter):
    path = os.environ.get("RCQ_KERNELS", "review220_kernels.tsv")
    if not _ROWS:
        return
    _write(path)
    files = collections.defaultdict(lambda: [0, 0.0, 0.0, 0.0, 0, 0, 0])
    for nodeid, _w, _s, wall, cpu, compiling, launches, built, new in _ROWS:
        s = files[nodeid.split("::")[0]]
        for i, v in enumerate((1, wall, cpu, compiling, launches, built, new)):
            s[i] += v
    tr = terminalreporter
    tr.section("review220: kernels built, and their families (same IR but for constants)")
    for name, (n, wall, cpu, compiling, launches, built, new) in sorted(files.items(), key=lambda x: -x[1][1]):
        tr.write_line(f"{name}: {n} tests, {wall:.1f} s wall, {cpu:.1f} s CPU, compiling {compiling:.1f} s, "
                      f"{launches} launches, {built} built in {new} families")
        many = sorted(((v[0], v[1], v) for v in _FAMILIES.get(name, {}).values() if v[0] > 1),
                      key=lambda x: -x[1])
        for count, secs, v in many[:8]:
            tr.write_line(f"    {count} kernels of one family, {secs:.2f} s compiling, first in {v[4]}: "
                          f"{differing(v[2], v[3])}")
    built = sum(a[0] for a in _ALL.values())
    tr.write_line(f"all files: {built} kernels built in {len(_ALL)} families; families in several files:")
    for count, secs, files in sorted(_ALL.values(), key=lambda a: -a[1])[:10]:
        if len(files) > 1:
            tr.write_line(f"    {count} kernels, {secs:.2f} s compiling, in {len(files)} files: {sorted(files)[:4]}")
    tr.write_line(f"per test: {path}")

"""How much of a test's time Dr.Jit spends compiling kernels: a pytest plugin (review210).

    cd <checkout> && HOME=$(mktemp -d) XDG_CACHE_HOME=~/.cache PYTHONPATH=.:benchmarks \
        python -m pytest -q -p no:cacheprovider -p review210_compile_share tests/FILE.py

(a fresh ``HOME``: an empty kernel cache ``~/.drjit``, as on CI's fresh machine, where every kernel is built
once; ``XDG_CACHE_HOME`` keeps the bundled scenes' folder). Each test's wall time, the seconds spent in
code generation and LLVM for the kernels it built (Dr.Jit's kernel history: launches not found in a cache),
its launches and kernels built, go to ``$RCQ_COMPILE_SHARE`` (default ``compile_share.tsv``), and one line
per file to the terminal's summary. In one process only: without ``-n`` (xdist workers are other processes),
and kernels built by a test's subprocesses are not counted.
"""

from __future__ import annotations

import collections
import os
import time

import pytest

_ROWS: list[tuple] = []


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history()  # (clears it)
    t0 = time.perf_counter()
    yield
    wall = time.perf_counter() - t0
    jit = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    built = [k for k in jit if not k.get("cache_hit")]
    compiling = sum(k.get("codegen_time", 0.0) + k.get("backend_time", 0.0) for k in built) / 1e3  # ms -> s
    _ROWS.append((item.nodeid, wall, compiling, len(jit), len(built)))


def pytest_terminal_summary(terminalreporter):
    path = os.environ.get("RCQ_COMPILE_SHARE", "compile_share.tsv")
    with open(path, "w", encoding="utf-8") as f:
        f.write("test\twall_s\tcompiling_s\tlaunches\tbuilt\n")
        for row in _ROWS:
            f.write("\t".join(str(x) for x in row) + "\n")
    files = collections.defaultdict(lambda: [0, 0.0, 0.0, 0, 0])
    for nodeid, wall, compiling, launches, built in _ROWS:
        s = files[nodeid.split("::")[0]]
        s[0] += 1
        s[1] += wall
        s[2] += compiling
        s[3] += launches
        s[4] += built
    terminalreporter.section("review210: Dr.Jit compile share")
    for name, (n, wall, compiling, launches, built) in sorted(files.items(), key=lambda x: -x[1][1]):
        terminalreporter.write_line(f"{name}: {n} tests, {wall:.1f} s, compiling {compiling:.1f} s "
                                    f"({100 * compiling / max(wall, 1e-9):.0f} %), {launches} launches, {built} built")
    terminalreporter.write_line(f"per test: {path}")

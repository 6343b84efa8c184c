"""Shared fixtures: the variant, the scenes' data, small scene builders.

The scenes come from the installed package (:mod:`rcq.scenes`), so the suite
tests an installed rcq, editable or not.

All tests run on ``llvm_ad_rgb`` (CI has no GPU). ``cuda_*`` is checked by
``benchmarks/device_check.py`` when a GPU is lent.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading

import pytest

# A suite started in the background of a non-interactive shell (`bash run.sh test &`, nohup) inherits SIGINT
# ignored (POSIX: asynchronous lists get SIG_IGN for SIGINT), and so would every rcq the tests start: the
# Ctrl-C tests then saw SIGINT do nothing (rcq study exited 0; session 10's fresh clones, four tests). A
# terminal's Ctrl-C is what they test, so the default handler is put back; exec resets a handled signal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: review236: the test processes build their kernels with LLVM's ``default<O0>`` pipeline, not Dr.Jit 1.5's
#: ``default<O2>`` (``jitc_llvm_compile`` runs that string through ``LLVMRunPasses`` before code generation,
#: which stays at Dr.Jit's own level, ``LLVMCodeGenLevelAggressive``). The middle-end was 41 % of a kernel's
#: build (thread CPU over 188 kernels of two test files, 5.9 to 7.0 of 14.8 to 17.0 s; O0: 0.03 to 0.05 s):
#: a build takes 0.57 to 0.60 of its time, three test files' CPU 0.75 to 0.87 (BENCHMARKS.md, review236).
#: No pass of the pipeline changes a float result (Dr.Jit's IR has no fast-math flags, and ``dr.fma`` is an
#: explicit ``llvm.fma``), so every value a test checks is the same, bit for bit (tests/test_review236.py:
#: renders, an AOV and gradients of both builds compared); the code runs slower, which these small scenes do
#: not feel. Only the pytest processes build at O0: a user's rcq, and the subprocesses the tests start (``rcq
#: render``, the device check, the study, Dask workers), build at O2, but they inherit ``DRJIT_CACHE_DIR`` and so
#: share the tests' cache (each loads kernels the other built: the same bits, test_review236). The kernels go to
#: that cache (``~/.drjit-rcq-tests-O0``, beside ``~/.drjit``; inside a ``DRJIT_CACHE_DIR`` the user set), not
#: into the user's, which Dr.Jit keys by the IR alone (an O0 kernel there would be loaded by a user's rcq).
#: ``RCQ_TEST_LLVM_O2=1`` or False here: Dr.Jit's own O2 and cache, the run before review236.
LLVM_PIPELINE_O0 = os.environ.get("RCQ_TEST_LLVM_O2") != "1"
_O0_CACHE = ".drjit-rcq-tests-O0"


#: review321: the test processes also generate code at LLVM's ``LLVMCodeGenLevelNone`` (FastISel, the fast register
#: allocator), not the ``LLVMCodeGenLevelAggressive`` Dr.Jit 1.5 passes to ``LLVMCreateTargetMachine`` when its LLVM
#: backend starts (``jitc_llvm_orcv2_init``: the ORCv2 JIT's target machine, from which every kernel's code is
#: generated). With review236's O0 pipeline, code generation was all of a build left (13.8 s of 14.1 over the 106
#: kernels of tests/march/test_extent.py, thread CPU); at level None it is 0.38 to 0.41 of that (BENCHMARKS.md,
#: review321). The level is an immediate (``mov $3, %r8d``) before each of the two calls through Dr.Jit's pointer
#: ``LLVMCreateTargetMachine``, found by its name in libdrjit-core.so's symbol table and patched before Dr.Jit
#: is imported (its LLVM backend starts at the import); nothing is changed where the symbol, the calls or their
#: immediates are not found as expected (another Dr.Jit), or where Dr.Jit was imported first. No value changes:
#: a code-generation level chooses instructions and registers, not IEEE results (no fast-math flags in Dr.Jit's
#: IR); tests/test_review321.py compares images and gradients bit for bit. The code runs slower (spilled
#: registers: the demo's 512^2 frame 0.96 against 0.24 s), which the suite's small scenes do not feel.
#: ``RCQ_TEST_LLVM_CODEGEN=3`` (0 to 3) sets another level; 3 is Dr.Jit's own. Its kernels go to a cache of their
#: own (Dr.Jit keys a kernel by its IR alone). Only the pytest processes: subprocesses keep Dr.Jit's level.
_CODEGEN_ENV = os.environ.get("RCQ_TEST_LLVM_CODEGEN", "0")
if _CODEGEN_ENV not in ("0", "1", "2", "3"):
    raise ValueError(f"RCQ_TEST_LLVM_CODEGEN: an LLVM code-generation level 0 to 3 (3: Dr.Jit's own), "
                     f"not {_CODEGEN_ENV!r}")
LLVM_CODEGEN_LEVEL = int(_CODEGEN_ENV)


def _core_path() -> str:
    """libdrjit-core.so's real path, found without importing Dr.Jit (whose import starts its LLVM backend)."""
    import importlib.util

    return os.path.realpath(os.path.join(importlib.util.find_spec("drjit").submodule_search_locations[0],
                                         "libdrjit-core.so"))


def _core_maps(path: str) -> list[tuple[int, int, str, int]]:
    """The library's mappings in this process (start, end, permissions, file offset), from /proc/self/maps."""
    maps = []
    with open("/proc/self/maps", encoding="utf-8") as f:
        for line in f:
            p = line.split()
            if len(p) >= 6 and os.path.realpath(p[5]) == path:
                lo, hi = (int(x, 16) for x in p[0].split("-"))
                maps.append((lo, hi, p[1], int(p[2], 16)))
    return maps


def _mprotect():
    """libc's ``mprotect`` (address, length, protection), to write into a mapping for an instant."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    libc.mprotect.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    return libc.mprotect


def _elf_symbol(path: str, name: str) -> int | None:
    """The value (the address relative to the library's base) of ``name`` in an ELF64 file's ``.symtab``."""
    import struct

    with open(path, "rb") as f:
        data = f.read()
    if data[:5] != b"\x7fELF\x02" or data[5] != 1:  # (64-bit, little-endian)
        return None
    shoff, = struct.unpack_from("<Q", data, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
    sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    want = name.encode() + b"\0"
    for sh in sections:
        if sh[1] != 2 or not sh[9]:  # SHT_SYMTAB
            continue
        strings = sections[sh[6]][4]
        for at in range(sh[4], sh[4] + sh[5], sh[9]):
            st_name = struct.unpack_from("<I", data, at)[0]
            if data[strings + st_name:strings + st_name + len(want)] == want:
                return struct.unpack_from("<Q", data, at + 8)[0]
    return None


def llvm_codegen_level(level: int | None = None) -> int | None:
    """The code-generation level Dr.Jit's LLVM backend creates its target machine with (read from the calls'
    immediates in libdrjit-core.so's mapped code); with ``level``, written there first, which takes effect only
    before the backend starts (before Dr.Jit's import). None where it cannot be read (another Dr.Jit, not
    Linux), or, with ``level``, where the backend has started already: nothing is changed."""
    if level is not None and level not in (0, 1, 2, 3):
        raise ValueError(f"level: an LLVM code-generation level 0 to 3, not {level!r}")
    if not sys.platform.startswith("linux"):
        return None
    try:
        return _llvm_codegen_level(level)
    except (OSError, AttributeError, TypeError, ValueError, IndexError, ImportError):
        return None  # (no /proc, no libc, no such library or symbol: Dr.Jit's own level, nothing changed)


def _llvm_codegen_level(level: int | None) -> int | None:
    import ctypes
    import re

    path = _core_path()
    pointer, tm = _elf_symbol(path, "LLVMCreateTargetMachine"), _elf_symbol(path, "jitc_llvm_tm")
    if pointer is None or tm is None:
        return None
    ctypes.CDLL(path)  # (loaded as the extension will find it; loading it starts no backend)
    maps = _core_maps(path)
    base = min(lo for lo, hi, perm, off in maps if off == 0)
    sites = []  # (the immediate's address) of each `mov $L, %r8d` followed within 48 bytes by the call
    for lo, hi, perm, _off in maps:
        if "x" not in perm:
            continue
        mem = ctypes.string_at(lo, hi - lo)
        for m in re.finditer(rb"\x41\xb8[\x00-\x03]\x00\x00\x00", mem):
            j = mem.find(b"\xff\x15", m.end(), m.end() + 48)  # call *disp32(%rip)
            if j >= 0 and lo + j + 6 + int.from_bytes(mem[j + 2:j + 6], "little", signed=True) == base + pointer:
                sites.append(lo + m.start() + 2)
    if len(sites) != 2:  # (Dr.Jit 1.5 creates two: the pass manager's and the JIT's)
        return None
    levels = {ctypes.c_uint8.from_address(a).value for a in sites}
    if level is not None and levels != {level}:
        if ctypes.c_uint64.from_address(base + tm).value:
            return None  # (the backend has started: its target machines exist; nothing changed)
        mprotect = _mprotect()
        for a in sites:
            page = a & ~0xFFF
            if mprotect(page, a + 1 - page, 7) != 0:  # PROT_READ | PROT_WRITE | PROT_EXEC
                return None
            ctypes.c_uint8.from_address(a).value = level
            mprotect(page, a + 1 - page, 5)  # PROT_READ | PROT_EXEC, as mapped
        levels = {ctypes.c_uint8.from_address(a).value for a in sites}
    return levels.pop() if len(levels) == 1 else None


if not LLVM_PIPELINE_O0:
    LLVM_CODEGEN_LEVEL = 3  # (RCQ_TEST_LLVM_O2=1: Dr.Jit's own build throughout, and its own cache)
elif LLVM_CODEGEN_LEVEL != 3 and llvm_codegen_level(LLVM_CODEGEN_LEVEL) != LLVM_CODEGEN_LEVEL:
    LLVM_CODEGEN_LEVEL = 3  # (not patched: Dr.Jit's own level)

if LLVM_PIPELINE_O0:
    # (review321: a cache of its own for another code-generation level, .drjit-rcq-tests-O0-cg0)
    _CACHE_NAME = _O0_CACHE + (f"-cg{LLVM_CODEGEN_LEVEL}" if LLVM_CODEGEN_LEVEL != 3 else "")
    _cache = os.path.abspath(os.environ.get("DRJIT_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".drjit"))
    if os.path.basename(_cache).startswith(_O0_CACHE):  # (xdist's workers inherit the controller's)
        _cache = os.path.join(os.path.dirname(_cache), _CACHE_NAME)
    else:
        # beside Dr.Jit's default ~/.drjit; inside a cache folder the user named (DRJIT_CACHE_DIR=/tmp: not in /)
        _cache = (os.path.join(_cache, _CACHE_NAME) if os.environ.get("DRJIT_CACHE_DIR")
                  else os.path.join(os.path.dirname(_cache), _CACHE_NAME))
    try:
        os.makedirs(_cache, exist_ok=True)
        os.environ["DRJIT_CACHE_DIR"] = _cache
    except OSError:  # (no writable place beside the cache: Dr.Jit's own O2 and cache, as before)
        LLVM_PIPELINE_O0 = False

import rcq  # noqa: E402
import rcq.scenes  # noqa: E402

rcq.set_variant("llvm_ad_rgb")

import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402


def llvm_pipeline(level: str | None = None) -> str | None:
    """The LLVM pass pipeline Dr.Jit's LLVM backend runs on each kernel it builds, read from the one copy of the
    string ``default<O2>`` in ``libdrjit-core.so``'s mapped read-only data; with ``level`` (``"O0"`` ...
    ``"O3"``) that copy is overwritten first (``mprotect``, same length). None where the string is not found
    (another Dr.Jit): nothing is changed, the tests run at Dr.Jit's own level."""
    if not sys.platform.startswith("linux"):
        return None  # (the mapping is read from /proc/self/maps: elsewhere Dr.Jit's own level)
    try:
        return _llvm_pipeline(level)
    except (OSError, AttributeError, TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(exc).startswith("level:"):
            raise
        return None  # (no /proc, no libc, no such library: Dr.Jit's own level, nothing changed)


def _llvm_pipeline(level: str | None) -> str | None:
    import ctypes

    found = []
    for lo, hi, perm, _off in _core_maps(_core_path()):
        if perm != "r--p":
            continue
        mem = ctypes.string_at(lo, hi - lo)
        i = mem.find(b"default<O")
        while i >= 0:
            if mem[i + 10:i + 12] == b">\0" and mem[i + 9:i + 10] in b"0123":
                found.append(lo + i)
            i = mem.find(b"default<O", i + 1)
    if len(found) != 1:
        return None
    addr = found[0]
    if level is not None:
        if level not in ("O0", "O1", "O2", "O3"):
            raise ValueError(f"level: one of O0, O1, O2, O3, not {level!r}")
        page, mprotect = addr & ~0xFFF, _mprotect()
        if mprotect(page, addr + 12 - page, 3) != 0:  # PROT_READ | PROT_WRITE
            return None
        ctypes.memmove(addr + 8, level.encode(), 2)
        mprotect(page, addr + 12 - page, 1)  # PROT_READ, as mapped
    return ctypes.string_at(addr, 11).decode()


if LLVM_PIPELINE_O0:
    llvm_pipeline("O0")


#: review300: ``RCQ_TEST_LLVM_TARGET=haswell`` (or ``cpu:width``, ``cpu:width:features``) builds the test
#: process's kernels for another CPU than this one, to see what a CI machine's float32 roundings do to a bound
#: measured here (session 31: CI failed test_review232 at 1.13e-6 where 2000 seeds here reached 7.8e-7). This
#: machine has AVX-512 (Dr.Jit: 16 lanes, ``rsqrt14``/``rcp14`` with a Newton step for ``dr.rsqrt``/``dr.rcp``);
#: a machine with AVX2 alone (GitHub's AMD EPYC 7763, Zen 3) gets 8 lanes and ``rsqrt``/``rcp`` with theirs:
#: another rounding of every normalised direction, and other lane and block partitions of each reduction.
#: Dr.Jit's ``jit_llvm_set_target`` (libdrjit-core.so's C++ symbol, not bound in Python) sets the kernels'
#: ``target-cpu``, ``target-features`` and vector width. The default features are Haswell's (AVX2, FMA: Dr.Jit
#: needs FMA on x86); the kernels' IR differs, so the kernel cache keeps them apart. Subprocesses a test starts
#: build for this CPU. Unset: this machine's own target (the run before review300).
LLVM_TARGET_FEATURES = "+avx,+avx2,+fma,+sse4.2,+f16c,+popcnt,+bmi,+bmi2,+lzcnt,+movbe"


def llvm_target(spec: str | None = None) -> tuple[str, str, int] | None:
    """Dr.Jit's LLVM target (cpu, features, vector width); with ``spec`` (``cpu[:width[:features]]``) set to
    that first. None where the symbols are not found (another Dr.Jit)."""
    import ctypes

    try:
        core = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
        width, cpu, feat = (core._Z21jit_llvm_vector_widthv, core._Z19jit_llvm_target_cpuv,
                            core._Z24jit_llvm_target_featuresv)
        setter = core._Z19jit_llvm_set_targetPKcS0_j
    except (OSError, AttributeError):
        return None
    width.restype = ctypes.c_uint32
    cpu.restype = feat.restype = ctypes.c_char_p
    if spec:
        name, _, rest = spec.partition(":")
        w, _, features = rest.partition(":")
        if not name or (w and w not in ("4", "8", "16")):
            raise ValueError(f"RCQ_TEST_LLVM_TARGET: cpu[:width[:features]], width 4, 8 or 16, not {spec!r}")
        setter.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
        setter(name.encode(), (features or LLVM_TARGET_FEATURES).encode(), int(w or 8))
    return cpu().decode(), (feat() or b"").decode(), int(width())


#: review300: ``RCQ_TEST_FAST_MATH=0`` turns Dr.Jit's ``JitFlag.FastMath`` off in the test process (on by default,
#: and so in every user's rcq). Under it the LLVM backend's ``dr.rcp`` and ``dr.rsqrt`` (Mitsuba's normalised
#: directions, its ray-box slabs, rcq's tables) are IEEE divisions and square roots, not the CPU's estimates
#: with a Newton step (AVX-512's ``rcp14`` and AVX2's 12-bit ``rcp`` round differently): the same bits on any
#: x86 machine. Nine tests of test_review103 and test_review36 that fail under ``RCQ_TEST_LLVM_TARGET=haswell``
#: pass with it (BENCHMARKS.md, review300). Off, Dr.Jit also stops folding a product with a literal 0 (``0 * inf``
#: is NaN), which the suite has not been run under: an experiment, not the suite's default.
FAST_MATH = os.environ.get("RCQ_TEST_FAST_MATH") != "0"
if not FAST_MATH:
    dr.set_flag(dr.JitFlag.FastMath, False)

if os.environ.get("RCQ_TEST_LLVM_TARGET"):
    dr.eval(dr.llvm.Float(1.0) + 1.0)  # (the LLVM backend initialised: before it, Dr.Jit ignores a target)
    llvm_target(os.environ["RCQ_TEST_LLVM_TARGET"])


#: review315: ``RCQ_TEST_THREADS=N`` runs the test process's kernels on N Dr.Jit threads (``dr.set_thread_count``,
#: before any test's kernel; the ``one_thread`` fixture still takes 1), and ``RCQ_TEST_BLOCK_SIZE=B`` (a power of
#: two, at least the vector width) sets Dr.Jit's LLVM block size (``jit_llvm_set_block_size``, libdrjit-core.so's
#: C++ symbol, not bound in Python; 16384 by default), to make a parallel sum's order vary on purpose: Dr.Jit
#: 1.5's LLVM launch cuts a kernel of up to 2 x B x N lanes into N blocks (one SIMD packet a block below N
#: packets), a larger one into blocks of B; a scatter-add (a film's ``ImageBlock.put`` in Expand mode: a copy
#: per thread, summed after; a gradient's atomics) then sums each entry's terms in the order the threads took the
#: blocks, which varies run to run (session 31's CI: test_review258 and test_review302 failed on it, both passing
#: here). CI runs 2 threads (2 cores); 1 is one order every run, 3 and 16 others again. Subprocesses a test
#: starts keep their own count. Unset: this machine's core count (the run before review315). One command:
#: ``for t in 1 3 16; do RCQ_TEST_THREADS=$t pytest -n 0 tests/test_x.py; done``.
def llvm_block_size(size: int | None = None) -> int | None:
    """Dr.Jit's LLVM block size, set to ``size`` first where given; None where the symbols are not found."""
    import ctypes

    try:
        core = ctypes.CDLL(os.path.join(os.path.dirname(dr.__file__), "libdrjit-core.so"))
        get, put = core._Z19jit_llvm_block_sizev, core._Z23jit_llvm_set_block_sizej
    except (OSError, AttributeError):
        return None
    get.restype = ctypes.c_uint32
    if size is not None:
        width = (llvm_target() or (0, 0, 16))[2]
        if size < width or size & (size - 1):
            raise ValueError(f"RCQ_TEST_BLOCK_SIZE: a power of two of at least {width} (the vector width), "
                             f"not {size}")  # (Dr.Jit's own refusal is a C++ exception through ctypes: an abort)
        put.argtypes = [ctypes.c_uint32]
        put(size)
    return int(get())


def _positive(name: str) -> int | None:
    text = os.environ.get(name)
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"{name}: a positive integer, not {text!r}")
    return value


TEST_THREADS = _positive("RCQ_TEST_THREADS")
TEST_BLOCK_SIZE = _positive("RCQ_TEST_BLOCK_SIZE")
#: ``RCQ_TEST_LAUNCH_BLOCKING=1``: Dr.Jit's LaunchBlocking flag for the whole run, the main thread then helping
#: with each kernel's blocks, which is what makes the threads' order of a parallel sum vary here: session 35's
#: audit found the thread count and block size alone did not show test_review238's race (its pre-fix sweep test
#: failed 4 of 6 runs with this at 3 threads and block size 8, 0 of several without; test_review149's method).
TEST_LAUNCH_BLOCKING = os.environ.get("RCQ_TEST_LAUNCH_BLOCKING", "") not in ("", "0")
if TEST_LAUNCH_BLOCKING:
    dr.set_flag(dr.JitFlag.LaunchBlocking, True)
if TEST_THREADS:
    dr.set_thread_count(TEST_THREADS)
if TEST_BLOCK_SIZE:
    dr.eval(dr.llvm.Float(1.0) + 1.0)  # (the LLVM backend initialised, as for a target)
    llvm_block_size(TEST_BLOCK_SIZE)


def pytest_report_header(config):
    import importlib.metadata
    import json

    url = json.loads(importlib.metadata.distribution("rcq").read_text("direct_url.json") or "{}")
    how = "editable install" if url.get("dir_info", {}).get("editable") else "installed, not editable"
    return (f"rcq {rcq.__version__} under test: {os.path.dirname(rcq.__file__)} ({how}); Dr.Jit's LLVM pipeline "
            f"{llvm_pipeline() or 'not found (Dr.Jit own level)'}, kernel cache {os.environ.get('DRJIT_CACHE_DIR')}, "
            f"LLVM target {(llvm_target() or ('not found',))[0]} x{(llvm_target() or (0, 0, '?'))[2]}, "
            f"{dr.thread_count()} threads, block size {llvm_block_size() or 'not found'}")


#: Tests that take 15 s or more on an idle 2-core machine (``--durations``): started first, so that neither
#: pytest-xdist worker ends the run with one of them alone (test_wheel.py and test_study.py came last in
#: the collection's order, and the other worker idled for their minute and more).
LONG_TESTS = (
    "tests/test_wheel.py::",
    "tests/test_study.py::test_quick_study",
    "tests/test_compare.py::test_compare_reports_the_environments_share",
    "tests/test_review20.py::test_the_contact_sheet_of_very_many_values_shows_an_evenly_spaced_choice",
    "tests/march/test_hard_scenes.py::test_512_cubed_grid",
    "tests/test_review29.py::test_device_check_dry_run_passes_and_writes_to_out",
    # the longest of the run of 15 Dec 02:00 (a loaded machine: 75 min in all), after those above
    "tests/test_gradients.py::test_reverse_matches_central_differences_of_the_twin[tf=linear-shading=phong]",
    "tests/test_fuzz_cli.py::test_fuzz_cli_subprocess",
    "tests/test_hostile.py::test_killed_sweep_resumes",
    "tests/test_precision_study.py::test_precision_study_quick",
    "tests/march/test_adaptive.py::test_gradients_replay_the_rays_own_step",
    # review269: the longest of the files it looked at (loaded, load 10: 196 and 135 s, and 271 s before its cut)
    "tests/test_review238.py::test_rcq_compare_of_an_own_phase_against_volpath",
    "tests/test_review232.py::test_central_differences_of_the_twin_hold_at_64_points",
)


#: review321: tests that run long at code-generation level None (their kernels' execution, not their builds: the
#: compares against volpath at many samples, whose kernels, Mitsuba's too, run unoptimised there). Session 33's
#: fresh clone, cold: 49 tests ran more than 1.5 times slower at level None, 393 -> 1044 worker-s (test_review250's
#: point light 41.9 -> 98.1 s, test_review238's three phases 53.6 -> 174.9 s), while 3327 others went 3916 -> 2193 s.
#: The level is fixed when Dr.Jit starts, so each of these runs in a pytest process of its own at Dr.Jit's level
#: (``RCQ_TEST_LLVM_CODEGEN=3``; the same test, its own fixtures; :func:`pytest_pyfunc_call`); a few seconds of
#: start each. The setup-heavy ones of that list are left out (their fixtures would run in both processes).
LEVEL3_TESTS = (
    "tests/test_review238.py::test_rcq_compare_of_an_own_phase_against_volpath",
    "tests/test_review250.py::test_a_point_lights_single_scattering_is_volpaths_to_its_standard_error",
    "tests/test_review266.py::test_rcq_compare_of_a_coloured_sigma_t_against_volpath",
    "tests/test_compare.py::test_compare_reports_the_environments_share",
    "tests/test_forward_mode.py::test_single_scattering_runs_forward_mode_as_the_symbolic_loop",
    "tests/test_review121.py::test_volpath_rows_are_measured_against_a_reference_that_hides_the_emitters_too",
    "tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters",
    "tests/march/test_env_scatter.py::test_environment_scattering_agrees_with_volpath",
    "tests/test_review182.py::test_a_point_light_inside_the_fog_is_compared_and_passes",
    "tests/test_review262.py::test_rcq_compare_of_a_coloured_albedo_against_volpath",
    "tests/test_review266.py::test_rcq_compare_sees_swapped_channels_under_a_white_light",
    "tests/march/test_scatter.py::test_wrong_phase_function_is_detected",
)
_OWN_PROCESS = "RCQ_TEST_OWN_PROCESS"  # (set in such a process: it runs its test itself)


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """A test of :data:`LEVEL3_TESTS`, where this process generates code at another level than Dr.Jit's: run in
    a pytest process of its own at Dr.Jit's level (``-P``: no checkout on ``sys.path``, the rcq under test as
    here), its outcome this test's (a failure with the child's report; a skip with its reason)."""
    if (LLVM_CODEGEN_LEVEL == 3 or os.environ.get(_OWN_PROCESS) or sys.version_info < (3, 11)  # (-P: 3.11)
            or pyfuncitem.get_closest_marker("own_process_level3") is None):
        return None
    import subprocess

    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_XDIST")}
    env.update({"RCQ_TEST_LLVM_CODEGEN": "3", _OWN_PROCESS: "1"})
    cmd = [sys.executable, "-P", "-m", "pytest", pyfuncitem.nodeid, "-q", "-rfEs", "-p", "no:cacheprovider",
           "-n", "0", "-m", ""]
    try:
        proc = subprocess.run(cmd, cwd=str(pyfuncitem.config.rootpath), env=env, capture_output=True, text=True,
                              timeout=1800)  # (the longest of them took 98 s cold at level None)
    except subprocess.TimeoutExpired:
        pytest.fail("in a process of its own at Dr.Jit's code-generation level: no result in 1800 s", pytrace=False)
    out = (proc.stdout + proc.stderr)[-6000:]
    if proc.returncode != 0:
        pytest.fail(f"in a process of its own at Dr.Jit's code-generation level (rc {proc.returncode}):\n{out}",
                    pytrace=False)
    if " 1 passed" not in " " + proc.stdout.strip().splitlines()[-1]:
        if " skipped" in proc.stdout:
            pytest.skip(f"in a process of its own: {out[-500:]}")
        pytest.fail(f"in a process of its own at Dr.Jit's code-generation level, not one pass:\n{out}",
                    pytrace=False)
    return True


def pytest_collection_modifyitems(config, items):
    """Two changes to the order of the run, none to what a test does (each is independent of order):

    * the tests of a module that share a module-scoped fixture of that module (test_wheel.py's wheel and
      venv, test_volpath.py's volpath batches, test_distributed.py's Dask cluster, ...) form one
      pytest-xdist group (``--dist loadgroup``, pyproject.toml), so that the fixture is made once, not
      once on each worker (``--dist load`` sent a module's consecutive tests to both workers);
    * the long tests (:data:`LONG_TESTS`) come first, groups first among them (xdist's loadgroup sends
      the groups of more tests first, then the single tests in this order).

    It also marks :data:`LEVEL3_TESTS` ``own_process_level3`` (each run in a process of its own)."""
    for item in items:
        module = item.nodeid.split("::")[0]
        info = getattr(item, "_fixtureinfo", None)
        defs = [d[-1] for d in info.name2fixturedefs.values() if d] if info is not None else []
        if any(d.scope == "module" and d.baseid == module for d in defs):
            item.add_marker(pytest.mark.xdist_group(module))
            _OWN_MODULE_FIXTURES.add(module)
        if item.nodeid.startswith(LEVEL3_TESTS):
            item.add_marker(pytest.mark.own_process_level3)
    long = [i for i in items if i.nodeid.startswith(LONG_TESTS)]
    items[:] = long + [i for i in items if not i.nodeid.startswith(LONG_TESTS)]


@pytest.fixture(scope="session", autouse=True)
def scene_data():
    """Every bundled scene and grid, in rcq.scenes.default_dir() (made once, kept between runs)."""
    return rcq.scenes.materialise(quiet=True)


#: the test modules that define a module-scoped fixture of their own (a scene, a wheel, a Dask cluster), filled
#: at collection (:func:`pytest_collection_modifyitems`)
_OWN_MODULE_FIXTURES: set = set()
#: a full collection (every object unfrozen) at every this-many module ends of a process, besides those above
FULL_COLLECTION_EVERY = 8
_module_ends = [0]


@pytest.fixture(scope="module", autouse=True)
def _gc_frozen(request):
    """The garbage collection after each test (:func:`_llvm_variant`) looks only at what is new since the one
    before: the objects that outlived a test are frozen (``gc.freeze``), so that a collection does not walk
    the imported modules again (Mitsuba, Dr.Jit, NumPy, SciPy, Matplotlib: 0.72 s a collection on this
    2-core machine at a load of 10, which each test's teardown spent). A module's end unfreezes them all
    and collects, so that what the module left in a reference cycle (a module-scoped scene) is freed: at the
    end of a module with a module-scoped fixture of its own, and at every :data:`FULL_COLLECTION_EVERY`-th
    module end of the process (what a cache let go later, still in a cycle). Session 36: that full collection
    at every module end was 336 of the cold run's 2276 worker-seconds (683 teardowns of 0.1 to 1.3 s, two a
    module: xdist's workers take turns at a module's tests, and each turn's end is a module end); the other
    modules' tests leave nothing in a cycle that their own teardowns did not collect (each test's garbage is
    collected before it is frozen, monkeypatch and function fixtures undone first)."""
    gc.collect()
    gc.freeze()
    yield
    _module_ends[0] += 1
    if request.node.nodeid in _OWN_MODULE_FIXTURES or _module_ends[0] % FULL_COLLECTION_EVERY == 0:
        gc.unfreeze()
        gc.collect()
        gc.freeze()


@pytest.fixture(autouse=True)
def _llvm_variant():
    if mi.variant() != "llvm_ad_rgb":
        rcq.set_variant("llvm_ad_rgb")
    yield
    dr.sync_thread()
    gc.collect()
    gc.freeze()


@pytest.fixture(autouse=True)
def _threads_restored():
    """Each test leaves Dr.Jit's thread count as it found it: a test left at 1 (an in-process ``-t 1``)
    made a later test's EXR read in the same process wait for ever (Mitsuba 3.9.1's OpenEXR reader on a
    one-thread pool: rcq.io.scene._loading_threads), which pytest-xdist's test order exposed."""
    n = dr.thread_count()
    yield
    if dr.thread_count() != n:
        dr.set_thread_count(n)


def no_figures(monkeypatch) -> None:
    """rcq's figures (compare's, a sweep's contact sheet and speed against error, a fit's loss and TF) laid out
    and written as empty files (session 35), for tests that read a command's lines, tables and image files and
    not its figures: their tight layout and PNG writing took about 3 s of a 14 s compare (profiled) and a large
    share of a small sweep or fit (e.g. test_review165's 4.5-7.7 -> 3.1-5.1 s warm, alternated).
    tests/test_figures.py, test_review104 and test_review119 draw and check the figures themselves."""
    from rcq.analysis import plots

    def save(fig, path, dpi=100):
        open(path, "wb").close()
        plots._plt().close(fig)

    monkeypatch.setattr(plots, "_save", save)


@pytest.fixture
def one_thread():
    """Dr.Jit's CPU kernels on one thread for the test: with several, a scatter-add (a data gradient into
    the grid) sums each voxel's terms in the order the threads reach them, which a loaded machine changes
    (1 ulp: 1.2e-7 between two equal gradients, seed 2327323893 beside two busy cores); a bit-for-bit
    comparison of two such sums needs the one order. A film's splats are such sums too (Mitsuba's
    ImageBlock::put, Dr.Jit's ReduceMode.Expand: a copy of the block per thread): a pixel whose terms come from
    two of the kernel's blocks (any filter wider than a box, Mitsuba's default gaussian; a box where a block
    boundary splits a pixel's samples) differs by an ulp or a few between two renders of one scene (stop 35's
    CI run; test_review149), so two renders compared bit for bit take this fixture too. (A scene that loads
    an EXR needs 2 threads to load: rcq.io.scene._loading_threads.)"""
    n = dr.thread_count()
    dr.set_thread_count(1)
    yield
    dr.set_thread_count(n)


@pytest.fixture
def rng(request):
    """A fresh random generator per test; the seed is printed on failure.

    Set RCQ_SEED to replay a failure.
    """
    seed = int(os.environ.get("RCQ_SEED") or int.from_bytes(os.urandom(4), "little"))
    print(f"random seed for {request.node.name}: {seed}")
    return np.random.default_rng(seed)


def scene_path(name: str) -> str:
    """A bundled scene (``demo.xml``) or grid (``data/demo.vol``) through the package API, never the source tree."""
    return rcq.scenes.path(name)


def homogeneous_cube_xml(path, *, width: int = 8, height: int = 8, film: str = "", shapes: str = "") -> str:
    """Write a tiny Mitsuba-style XML scene to ``path`` and return it as a string: raycast, a camera on +z,
    a constant sky and a cube of homogeneous absorbing medium (sigma_t 0.5), with ``film``'s extra
    properties and the extra ``shapes``."""
    path.write_text(f"""<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="{width}"/><integer name="height" value="{height}"/>{film}
        </film>
    </sensor>
    <emitter type="constant"/>{shapes}
    <shape type="cube"><bsdf type="null"/>
        <medium type="homogeneous" name="interior">
            <float name="sigma_t" value="0.5"/><float name="albedo" value="0"/>
        </medium>
    </shape>
</scene>""", encoding="utf-8")
    return str(path)


def columns(cls, a):
    """``cls`` (a Dr.Jit 3-vector type) of the (N, 3) array ``a``'s columns, each copied to 64-byte aligned memory
    (:func:`rcq.backend.device_array`). review308: ``cls(*a.T.astype(np.float32))`` hands Dr.Jit three strided rows,
    each copied on its own to memory NumPy's allocator places (16-byte aligned), which Dr.Jit maps; it traces a
    mapped input's loads ``align 1`` or aligned by whether that starts on a packet's boundary (32 bytes on AVX2), so
    the same kernel hashed differently from one call to the next and LLVM built it afresh (6 to 13 s each, loaded).
    review314 moved it here from test_review167 for the other tests' replays (test_gradients' ``_reverse``,
    test_review117's, 131's, 289's)."""
    from rcq.backend import device_array

    return cls(*(device_array(mi.Float, c) for c in np.asarray(a, np.float32).T))


def camera_direction(scene):
    """The scene's camera rays' direction as this CPU's float32 makes it (review316), (1, 3) float64.

    Mitsuba normalises it with Dr.Jit's FastMath ``dr.rsqrt`` (the CPU's estimate and a Newton step): the
    head-on ray is (0, 0, -1) on AVX-512 and on AMD Zen 3, (0, 0, -0.99999994) under Intel's AVX2 ``rsqrtps``
    (review300: the haswell target on an Intel core), and the kernel marches that ray: every t along it an ulp
    long. The twin takes the same ray, so that what it checks is the march, not the CPU's rounding of the
    camera."""
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))
    return np.array(ray.d, dtype=np.float64).reshape(1, 3)


def grid_scene(data, *, integrator=None, to_world=None, sensor=None, env=None, scale=1.0,
               albedo=0.0, res=(8, 8)):
    """A scene dict: one cube-shaped grid volume of ``data`` (Z, Y, X)."""
    to_world = to_world if to_world is not None else mi.ScalarTransform4f()
    vol_to_world = to_world @ mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)
    d = {
        "type": "scene",
        "integrator": integrator or {"type": "raycast"},
        "sensor": sensor or {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
            "film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "cube": {
            "type": "cube",
            "to_world": to_world,
            "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous",
                "albedo": albedo,
                "scale": scale,
                "sigma_t": {
                    "type": "gridvolume",
                    "data": mi.TensorXf(np.asarray(data, dtype=np.float32)[..., None]),
                    "to_world": vol_to_world,
                },
            },
        },
    }
    if env is not None:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": env}}
    return d


class CompareJudged(Exception):
    """Raised where a compare stopped by :func:`compare_verdict` has its agreement's verdict."""


def compare_verdict(monkeypatch, path, out, *, res=16, progress=lambda line: None, **kw):
    """The agreement's verdict (:func:`rcq.analysis.stats.agreement`'s first value) of ``run_compare(path, out,
    res=res, quick=True, progress=progress, **kw)``, the compare stopped there (session 37: its speed rows, plots and
    report, most of a --quick compare's time, are not what the tests that call this check; what compare finds before
    the verdict it says as ``progress`` lines). Each call patches ``compare.agreement`` anew (``monkeypatch``)."""
    from rcq.analysis import compare, stats

    verdicts = []

    def judged(*a, **k):
        verdicts.append(stats.agreement(*a, **k)[0])
        raise CompareJudged

    monkeypatch.setattr(compare, "agreement", judged)
    with pytest.raises(CompareJudged):
        compare.run_compare(str(path), str(out), res=res, quick=True, progress=progress, **kw)
    return verdicts[0]


def sigint_state() -> tuple:
    """SIGINT's state in this process as a child it starts inherits it: Python's handler, and the kernel's
    ignored and blocked bits for SIGINT (``/proc/self/status``'s SigIgn and SigBlk, the calling thread's mask;
    both survive ``exec``, so a child of a process that ignores or blocks SIGINT never sees a Ctrl-C)."""
    ign = blk = None
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith(("SigIgn:", "SigBlk:")):
                    bit = bool(int(line.split()[1], 16) >> (signal.SIGINT - 1) & 1)
                    ign, blk = (bit, blk) if line.startswith("SigIgn:") else (ign, bit)
    except OSError:  # (no /proc: Python's handler alone)
        pass
    return signal.getsignal(signal.SIGINT), ign, blk


@pytest.fixture(autouse=True)
def _sigint_as_found():
    """Each test leaves SIGINT as it found it (Python's handler, not ignored, not blocked), else it fails and
    the state is put back. Stop 36's CI run: test_cli_errors.py::test_readme_interrupt_row's ``rcq study``
    ran to its end, exit 0, on its Ctrl-C; a child started with SIGINT ignored does exactly that (measured:
    exit 0, nothing on stderr, as in CI), and only a test before it in the same worker could have left it so."""
    before = sigint_state()
    yield
    after = sigint_state()
    if after != before:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, before[0] if before[0] is not None else signal.default_int_handler)
            if after[2] and not before[2]:
                signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        pytest.fail(f"the test left SIGINT as (handler, ignored, blocked) = {after!r}, not {before!r} as it found "
                    "it (put back): a later test's child would inherit it", pytrace=False)

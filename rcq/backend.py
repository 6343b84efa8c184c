"""Finding a usable libLLVM for Dr.Jit and choosing a Mitsuba variant.

Dr.Jit's LLVM backend (the ``llvm_*`` variants) loads ``libLLVM`` at run
time. Version 14 is refused by Dr.Jit with a misleading "could not be found"
message, and version 15 loads but *aborts the process* on the first kernel
that uses float min/max. Nothing after an abort can be caught, so this
module picks the library itself, before Dr.Jit looks:

* ``DRJIT_LIBLLVM_PATH`` set by the user is checked (the file exists, its
  version is 17 or newer where the file name tells it);
* otherwise the usual library folders are searched and the newest libLLVM of
  version 17 or newer is exported as ``DRJIT_LIBLLVM_PATH``;
* when none is usable, choosing an ``llvm_*`` variant raises
  :class:`BackendError` with the command that fixes it.

This module must not import drjit or mitsuba at module level: the variable
has to be set before Dr.Jit initialises its LLVM backend.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import struct
import sys

from rcq.errors import BackendError

#: Oldest libLLVM version known not to abort Dr.Jit 1.5 (15 aborts, 16 is
#: untested, 19 is verified).
MIN_LLVM_VERSION = 17

SEARCH_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
)

FIX_HINT = (
    "Dr.Jit's CPU backend needs libLLVM {min} or newer (19 is verified). "
    "On Debian/Ubuntu: `apt-get install libllvm19`, then set "
    "DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1 (or let rcq find it). "
    "Alternatively use a CUDA variant (--variant cuda_ad_rgb) on a machine with an NVIDIA GPU."
).format(min=MIN_LLVM_VERSION)

_VERSION_RE = re.compile(r"libLLVM(?:[-.](?:so\.)?)?(\d+)")


def elf_soname(path: str) -> str | None:
    """The ``DT_SONAME`` of an ELF shared library (``libLLVM-15.so.1``), read from its section headers;
    None when the file is not ELF or names none. A copy or a hard link keeps it whatever its file name."""
    try:
        with open(path, "rb") as fh:
            ident = fh.read(64)
            if len(ident) < 64 or ident[:4] != b"\x7fELF" or ident[4] not in (1, 2) or ident[5] not in (1, 2):
                return None
            wide, end = ident[4] == 2, "<" if ident[5] == 1 else ">"
            shoff, shentsize, shnum = (struct.unpack_from(end + "Q", ident, 0x28)[0] if wide
                                       else struct.unpack_from(end + "I", ident, 0x20)[0],
                                       *struct.unpack_from(end + "HH", ident, 0x3A if wide else 0x2E))
            sec = end + ("IIQQQQIIQQ" if wide else "IIIIIIIIII")
            fh.seek(shoff)
            table = fh.read(shentsize * shnum)
            sections = [struct.unpack_from(sec, table, i * shentsize) for i in range(shnum)
                        if (i + 1) * shentsize <= len(table)]
            for _name, kind, _flags, _addr, offset, size, link, *_ in sections:
                if kind != 6 or link >= len(sections):  # SHT_DYNAMIC; its sh_link: the string table
                    continue
                fh.seek(offset)
                dyn = fh.read(min(size, 1 << 20))
                entry = end + ("qQ" if wide else "iI")
                step = struct.calcsize(entry)
                for i in range(len(dyn) // step):
                    tag, value = struct.unpack_from(entry, dyn, i * step)
                    if tag == 14:  # DT_SONAME
                        fh.seek(sections[link][4] + value)
                        return fh.read(256).split(b"\0", 1)[0].decode("ascii", "replace")
                    if tag == 0:
                        break
    except (OSError, struct.error):
        return None
    return None


def is_elf(path: str) -> bool:
    """Whether ``path`` starts as an ELF file does (a shared library on Linux)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == b"\x7fELF"
    except OSError:
        return False


def llvm_version_of(path: str) -> int | None:
    """The major version of a libLLVM file, read from its ELF soname, else from its (resolved) name.

    ``libLLVM-19.so`` -> 19, ``libLLVM.so.19.1`` -> 19, ``libLLVM-14.0.6.so.1``
    -> 14; a copy of ``libLLVM-15.so.1`` named ``libllvm.so`` -> 15 (its soname). Returns None when
    neither a name in the symlink chain nor the soname tells the version.
    """
    names = [elf_soname(path) or ""] if os.path.isfile(path) else []
    names += [os.path.basename(path), os.path.basename(os.path.realpath(path))]
    for name in names:
        m = _VERSION_RE.search(name)
        if m:
            return int(m.group(1))
    return None


def find_libllvm(globs: tuple[str, ...] = SEARCH_GLOBS) -> tuple[str | None, list[str]]:
    """Search for the newest usable libLLVM.

    Returns ``(path, rejected)``: the chosen file (None if none is usable)
    and a list of ``"file (version N)"`` strings of the files that were
    found but are too old, for error messages.
    """
    best: tuple[int, str] | None = None
    rejected = []
    for pattern in globs:
        for path in sorted(glob.glob(pattern)):
            if not os.path.isfile(path):
                continue
            version = llvm_version_of(path)
            if version is None:
                continue
            if version < MIN_LLVM_VERSION:
                rejected.append(f"{path} (version {version})")
                continue
            if best is None or version > best[0]:
                best = (version, path)
    return (best[1] if best else None), rejected


#: where the dynamic loader looks for a bare library name, after $LD_LIBRARY_PATH (its usual folders, not
#: its cache)
LOADER_DIRS = ("/lib/x86_64-linux-gnu", "/usr/lib/x86_64-linux-gnu", "/lib/aarch64-linux-gnu",
               "/usr/lib/aarch64-linux-gnu", "/lib64", "/usr/lib64", "/lib", "/usr/lib", "/usr/local/lib")


def _on_library_path(name: str) -> str | None:
    """The file the loader would find for the bare library name ``name``, or None."""
    for folder in [d for d in os.environ.get("LD_LIBRARY_PATH", "").split(":") if d] + list(LOADER_DIRS):
        path = os.path.join(folder, name)
        if os.path.isfile(path):
            return path
    return None


_STATE: dict = {"configured": False, "problem": None}


def configure_llvm() -> str | None:
    """Export ``DRJIT_LIBLLVM_PATH`` for Dr.Jit; remember any problem.

    Called once by ``import rcq``. Never raises: the problem (if any) is
    raised by :func:`check_llvm` when an LLVM variant is requested.
    Returns the path in use, or None.
    """
    _STATE["configured"] = True
    _STATE["problem"] = None
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user and "/" not in user and not os.path.isfile(user):
        # a bare file name (libLLVM.so.19.1): Dr.Jit's dlopen looks for it on the loader's path, so does rcq
        found = _on_library_path(user)
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = user = found
    if user:
        if not os.path.isfile(user):
            _STATE["problem"] = (f"DRJIT_LIBLLVM_PATH={user!r} is not a file"
                                 + (" (nor on the library path)" if "/" not in user else "") + ". " + FIX_HINT)
            return None
        version = llvm_version_of(user)
        if version is not None and version < MIN_LLVM_VERSION:
            _STATE["problem"] = (
                f"DRJIT_LIBLLVM_PATH={user!r} is libLLVM {version}, which Dr.Jit cannot use "
                f"(14 is refused, 15 aborts the process). " + FIX_HINT
            )
            # Keep Dr.Jit from loading it and aborting later.
            os.environ["DRJIT_LIBLLVM_PATH"] = "/nonexistent/rcq-refused-old-libLLVM"
            return None
        if sys.platform.startswith("linux") and not is_elf(user):
            _STATE["problem"] = (f"DRJIT_LIBLLVM_PATH={user!r} is not a shared library (no ELF header): "
                                 "point it at a libLLVM.so, or unset it to let rcq find one. " + FIX_HINT)
            os.environ["DRJIT_LIBLLVM_PATH"] = "/nonexistent/rcq-refused-non-library"
            return None
        soname = elf_soname(user)
        if soname and not soname.lower().startswith("libllvm"):
            _STATE["problem"] = (f"DRJIT_LIBLLVM_PATH={user!r} is {soname}, not libLLVM: point it at a "
                                 "libLLVM.so, or unset it to let rcq find one. " + FIX_HINT)
            os.environ["DRJIT_LIBLLVM_PATH"] = "/nonexistent/rcq-refused-non-libLLVM"
            return None
        return user
    path, rejected = find_libllvm()
    if path is None:
        found = "; found only: " + ", ".join(rejected) if rejected else "; found none"
        _STATE["problem"] = f"No libLLVM {MIN_LLVM_VERSION}+ was found{found}. " + FIX_HINT
        # Without this, Dr.Jit would glob for libLLVM itself and might load
        # version 15, which aborts the interpreter on the first kernel.
        os.environ["DRJIT_LIBLLVM_PATH"] = "/nonexistent/rcq-found-no-usable-libLLVM"
        return None
    os.environ["DRJIT_LIBLLVM_PATH"] = path
    return path


@contextlib.contextmanager
def quiet_llvm_init():
    """Around the first ``import mitsuba``: when :func:`configure_llvm` refused the libLLVM (and pointed
    ``DRJIT_LIBLLVM_PATH`` at a path that is not there), Dr.Jit's LLVM initialisation prints two lines
    about that made-up path (``jit_find_library(): Unable to load "/nonexistent/rcq-..."``) on the
    process's stderr: they go to /dev/null, and :func:`check_llvm`'s one line says what is wrong. With a
    usable libLLVM, or Dr.Jit already initialised, stderr is left alone."""
    import sys

    if not _STATE["problem"] or "drjit" in sys.modules:
        yield
        return
    try:
        sys.stderr.flush()
        saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    except (OSError, ValueError, AttributeError):  # no fd 2 (a service without stderr)
        yield
        return
    os.dup2(null, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def check_llvm() -> None:
    """Raise :class:`BackendError` when no usable libLLVM was configured."""
    if not _STATE["configured"]:
        configure_llvm()
    if _STATE["problem"]:
        raise BackendError(_STATE["problem"])


DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_PREFIXES = ("llvm_", "cuda_")


def set_variant(variant: str | None = None) -> str:
    """Select a Mitsuba variant, with clear errors instead of aborts.

    ``variant`` defaults to ``$RCQ_VARIANT`` or ``llvm_ad_rgb``. Only JIT
    variants (``llvm_*``, ``cuda_*``) run the ray caster.
    """
    import mitsuba as mi

    # a variant set in the environment (a shell's profile, a job script) is named as such: the user may not
    # remember it, and unsetting it or --variant is the fix
    origin = " (from $RCQ_VARIANT: unset it or give --variant)" if not variant and os.environ.get("RCQ_VARIANT") else ""
    variant = variant or os.environ.get("RCQ_VARIANT") or DEFAULT_VARIANT
    if variant not in mi.variants():
        raise BackendError(
            f"variant {variant!r}{origin} is not in this Mitsuba build; available: "
            + ", ".join(v for v in mi.variants() if v.startswith(SUPPORTED_PREFIXES))
        )
    if not variant.startswith(SUPPORTED_PREFIXES):
        raise BackendError(
            f"variant {variant!r}{origin} is not a JIT variant; raycast needs llvm_* or cuda_* "
            f"(e.g. {jit_twin(variant)}; {jit_variants_line()})"
        )
    if variant.startswith("llvm_"):
        check_llvm()
    elif not cuda_available():
        raise BackendError(no_cuda_message(variant, origin))
    try:
        mi.set_variant(variant)
    except Exception as exc:  # Dr.Jit raises ImportError/RuntimeError here
        if mi.variant() == variant:  # the variant started; a variant callback failed (rcq's plugins' import)
            raise BackendError(f"variant {variant!r} started, but loading the plugins for it failed: "
                               f"{type(exc).__name__}: {str(exc).rstrip('. ')} (not a problem of the "
                               f"{'GPU' if variant.startswith('cuda_') else 'libLLVM'}; RCQ_DEBUG=1 shows where)"
                               ) from exc
        if variant.startswith("cuda_"):
            raise BackendError(no_cuda_message(variant, origin, str(exc))) from exc
        raise BackendError(f"could not start variant {variant!r}{origin}: {str(exc).rstrip('. ')}. "
                           f"{FIX_HINT}") from exc
    return variant


def require_variant(what: str) -> str:
    """The Mitsuba variant set, or :class:`BackendError` saying to set one where none is (``import rcq`` sets
    none, as ``import mitsuba``): ``what`` is the call that needs it. Before (review89), rcq's scan render from
    Python failed deep in Mitsuba's parser, "TypeError: __init__(): incompatible function arguments ...
    Invoked with types: mitsuba.parser.ParserConfig, NoneType", a scene's load with "No variant was set!"."""
    import mitsuba as mi

    variant = mi.variant()
    if not variant:
        raise BackendError(f"{what}: no Mitsuba variant is set: call rcq.set_variant() first (llvm_ad_rgb, the "
                           "default, or $RCQ_VARIANT; cuda_ad_rgb on an NVIDIA GPU)")
    return variant


def jit_twin(variant: str) -> str:
    """The CPU JIT variant of a scalar one where this Mitsuba has it (``scalar_spectral`` -> ``llvm_ad_spectral``),
    else the default."""
    import mitsuba as mi

    twin = "llvm_ad_" + variant.split("_", 1)[1] if variant.startswith("scalar_") else variant
    return twin if twin in mi.variants() and twin.startswith(SUPPORTED_PREFIXES) else DEFAULT_VARIANT


def jit_variants_line() -> str:
    """'built here: ...', the JIT variants of this Mitsuba build (those raycast can run in)."""
    import mitsuba as mi

    return "built here: " + ", ".join(v for v in mi.variants() if v.startswith(SUPPORTED_PREFIXES))


def cpu_twin(variant: str) -> str:
    """The CPU variant of a CUDA one (``cuda_ad_rgb`` -> ``llvm_ad_rgb``); an LLVM variant itself."""
    return "llvm_" + variant[len("cuda_"):] if variant.startswith("cuda_") else variant


def rgb_variant(variant: str | None) -> str:
    """The RGB variant of ``variant``'s backend, for refusals of a spectral one: ``cuda_ad_spectral`` ->
    ``cuda_ad_rgb`` (the GPU kept), ``llvm_ad_spectral_polarized`` -> ``llvm_ad_rgb``; the default otherwise."""
    if not variant or not variant.startswith(SUPPORTED_PREFIXES) or "_spectral" not in variant:
        return DEFAULT_VARIANT
    return variant.split("_spectral")[0] + "_rgb"


def cuda_available() -> bool:
    """Whether Dr.Jit's CUDA backend started here (a CUDA driver, ``libcuda.so``, and a device found);
    False, never an exception or an abort, where either is missing."""
    try:
        import drjit as dr

        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # an old Dr.Jit or a broken driver: not usable
        return False


def no_cuda_message(variant: str, origin: str = "", detail: str = "") -> str:
    """What to do when ``variant`` (a ``cuda_*`` one) cannot start: the CPU variant to use instead, in the
    command line's words and in Python's. Dr.Jit's own text (``detail``; "Make sure to call
    jit_init(JitBackend::CUDA)", an instruction for C++ callers) only in parentheses."""
    cpu = cpu_twin(variant)
    seen = f" (Dr.Jit: {detail.strip().rstrip('.')})" if detail else ""
    return (f"variant {variant!r}{origin} needs an NVIDIA GPU and its CUDA driver (libcuda.so), and Dr.Jit "
            f"found none on this machine{seen}. Render on the CPU instead: give --variant {cpu} (or leave "
            f"--variant and $RCQ_VARIANT unset: {DEFAULT_VARIANT} is the default); in Python "
            f"rcq.set_variant({cpu!r})")


#: where Dr.Jit's LLVM backend wants an array that it reads in packets to start (16 float32 lanes)
DEVICE_ALIGN = 64

#: the most lanes one kernel launch of a render may have (review224). Dr.Jit's LLVM backend splits a launch
#: into blocks of ``jitc_llvm_block_size`` = 16384 lanes as ``(size + 16383) / 16384`` in uint32 arithmetic,
#: which wraps past 2^32 - 16384 lanes: the kernel then runs no block and the image comes back all zeros, in
#: milliseconds, for Mitsuba's own integrators too (path, 16x16 pixels at 16777215 spp = 2^32 - 256 lanes:
#: 0.0 in 0.13 s; at 2^31 lanes 0.5, the environment's radiance, in 49 s; zeros from 2^32 - 14336 lanes, not
#: at 2^32 - 16384). CUDA's launches round to blocks of at most 1024 threads, within this bound
MAX_LANES = 2**32 - 16384


def device_array(cls, values):
    """``cls(values)`` (a Dr.Jit array type) from a copy of the NumPy array ``values`` that starts on a
    :data:`DEVICE_ALIGN`-byte boundary.

    Dr.Jit's LLVM backend maps a NumPy array's memory instead of copying it, and marks it unaligned
    unless it starts on a multiple of 64 bytes; a gather of adjacent values (``dr.gather(mi.Vector4f,
    ...)``) from unaligned memory is traced as separate gathers instead of one packet. Where NumPy
    happened to allocate the array then chose between two kernels (measured: a 64-point TF's segment
    table, 939 or 932 operations), so a ``params.update()`` could recompile a kernel that should have
    been reused. Other backends copy the values either way."""
    return cls(aligned_copy(values))


def aligned_copy(values, dtype=None):
    """A copy of the NumPy array ``values`` (as ``dtype``, default its own) that starts on a
    :data:`DEVICE_ALIGN`-byte boundary: what :func:`device_array` hands to Dr.Jit."""
    import numpy as np

    a = np.asarray(values)
    dtype = a.dtype if dtype is None else np.dtype(dtype)
    buf = np.empty(a.size * dtype.itemsize + DEVICE_ALIGN, np.uint8)
    start = (-buf.ctypes.data) % DEVICE_ALIGN
    view = buf[start:start + a.size * dtype.itemsize].view(dtype).reshape(a.shape)
    view[...] = a
    return view


def owned_copy(x):
    """``x`` (a Dr.Jit array, or a static vector of them: ``mi.Point3f``, ``mi.Color3f``) with each evaluated LLVM
    leaf copied to :data:`DEVICE_ALIGN`-byte aligned memory (:func:`device_array`); unevaluated leaves, leaves that
    carry gradients and other backends' are returned as they are.

    review314: a user's ``mi.Point3f(*o.T.astype(np.float32))`` is mapped by Dr.Jit's LLVM backend, each row traced
    ``align 1`` or ``align 64`` by where NumPy put it, so a kernel that reads it (a replay of 14111 operations)
    hashed differently from one call to the next and was built afresh each time (review308: 6 to 13 s of LLVM, loaded).
    An evaluated leaf may be such a mapping (Dr.Jit does not say): the copy costs a read-back and a memcpy of the
    rays, where a sensor's rays (unevaluated, fused into the kernel) are not touched. CUDA copies NumPy either way."""
    import drjit as dr
    import numpy as np

    if x is None or not dr.is_jit_v(x):
        return x
    if dr.depth_v(x) > 1:
        leaves = [owned_copy(c) for c in x]
        return x if all(a is b for a, b in zip(leaves, x, strict=True)) else type(x)(*leaves)
    if ( dr.backend_v(x) != dr.JitBackend.LLVM or x.state != dr.VarState.Evaluated
            or dr.grad_enabled(x)):
        return x
    return device_array(type(x), np.asarray(x))


def other_variant(obj, what: str) -> str | None:
    """Where ``obj`` (a Mitsuba object: a scene, an integrator's base class) belongs to another variant than the
    current one, a sentence saying so and what to do (Mitsuba's own ``mi.render`` says a bare AssertionError, a
    direct ``integrator.render`` a TypeError of an emitter's ``eval``); else None. ``obj`` may be a class."""
    import mitsuba as mi

    cls = obj if isinstance(obj, type) else type(obj)
    current = mi.variant()
    made_in = next((v for v in mi.variants() if v != current and any(
        getattr(sys.modules.get(f"mitsuba.{v}"), name, None) in cls.__mro__
        for name in ("Scene", "Integrator"))), None)
    if made_in is None:
        return None
    return (f"{what} was loaded in Mitsuba variant {made_in!r}, and the variant is now {current!r}: Mitsuba's objects "
            f"work in the variant they were made in; mi.set_variant({made_in!r}) to render it, or load it again")

r"""A new user's review of rcq in their own environment: what libLLVM, variant, home folder, scene folder,
locale and way of starting it they have. Each test runs the installed ``rcq`` in a subprocess with a
changed environment (outside the checkout); its docstring says what the user did, what happened before
and what happens now."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

RCQ = os.path.join(os.path.dirname(sys.executable), "rcq")
LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"


def _rcq(args, tmp_path, cwd=None, **env):
    """``rcq ARGS`` with ``env`` changed (a value None: unset), from ``cwd`` (default ``tmp_path``)."""
    e = dict(os.environ)
    for k, v in env.items():
        if v is None:
            e.pop(k, None)
        else:
            e[k] = v
    return subprocess.run([RCQ, *args], capture_output=True, env=e, cwd=cwd or tmp_path, timeout=120)


def _scenes_here(folder) -> int:
    """``rcq scenes -o FOLDER`` in this process: a test's set-up, not what it checks (review318: a subprocess
    fewer, about 2.5 s of CPU)."""
    from rcq import cli

    return cli.main(["scenes", "-o", str(folder)])


def _last_line(proc) -> str:
    return proc.stderr.decode("utf-8", "replace").strip().splitlines()[-1]


@pytest.mark.skipif(not os.path.isfile(LLVM15), reason="needs Debian's libLLVM 15")
def test_a_renamed_copy_of_libllvm_15_is_refused_by_its_soname(tmp_path):
    r"""A user copies the system's libLLVM to a folder of their own under a plain name, ``cp
    libLLVM-15.so.1 ~/lib/libllvm.so``, and sets ``DRJIT_LIBLLVM_PATH=~/lib/libllvm.so``. Before: the
    name tells no version, so rcq let Dr.Jit load it, and the first kernel aborted the process (LLVM
    ERROR: Cannot select ... fminimum; exit status 134, SIGABRT, a page of LLVM's dump). Now rcq reads
    the version from the library's ELF soname (libLLVM-15.so.1) and refuses it in one line, exit 2."""
    lib = tmp_path / "libllvm.so"
    shutil.copyfile(LLVM15, lib)
    proc = _rcq(["render", "demo", "-D", "res=8", "-D", "spp=1", "-o", str(tmp_path / "x.exr")], tmp_path,
                DRJIT_LIBLLVM_PATH=str(lib), RCQ_SCENES=str(tmp_path / "scenes"))
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = _last_line(proc)
    assert line.startswith("rcq: error: ") and "is libLLVM 15" in line and "apt-get install libllvm19" in line


def test_a_libllvm_path_that_is_no_library_is_named(tmp_path):
    r"""A user sets ``DRJIT_LIBLLVM_PATH`` to a file that is not a shared library (a text file, a
    linker script, a download that failed). Before: ``rcq: error: could not start variant 'llvm_ad_rgb':
    ... the LLVM shared library ("libLLVM.so") could not be found! Set the DRJIT_LIBLLVM_PATH environment
    variable ...``: it told the user to set the variable they had set. Now: ``DRJIT_LIBLLVM_PATH='...'
    is not a shared library (no ELF header)``, what to do, exit 2."""
    lib = tmp_path / "libLLVM.so"
    lib.write_text("INPUT(libLLVM.so.19.1)\n")
    proc = _rcq(["render", "demo", "-o", str(tmp_path / "x.exr")], tmp_path, DRJIT_LIBLLVM_PATH=str(lib),
                RCQ_SCENES=str(tmp_path / "scenes"))
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = _last_line(proc)
    assert line.startswith(f"rcq: error: DRJIT_LIBLLVM_PATH={str(lib)!r} is not a shared library"), line


@pytest.mark.parametrize("where", ["HOME", "XDG_CACHE_HOME", "RCQ_SCENES"])
def test_an_unwritable_scene_folder_says_which_variable_to_change(tmp_path, monkeypatch, capsys, where):
    r"""A user whose home is not a writable folder (a service account's HOME, a container's, here a
    file) renders a bundled scene, ``rcq render demo -o out/x.exr``; or points ``XDG_CACHE_HOME`` or
    ``RCQ_SCENES`` at a file. Before: ``rcq: error: cannot make the output folder '.../.cache': a file of
    that name ... is in the way; give -o another path``: -o was fine, and changing it changed nothing.
    Now: the scenes' folder is named with the variable it came from and what to do (set RCQ_SCENES to a
    writable folder, or ``rcq scenes -o DIR``); exit 2, nothing written. (In this process since session 35:
    the three variables are read at the call, in rcq.scenes.default_dir and _default_unwritable, not at the
    interpreter's start; an interpreter start fewer, about 1 s a case.)"""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder\n")
    env = {"HOME": str(tmp_path), "XDG_CACHE_HOME": None, "RCQ_SCENES": None}
    env[where] = str(blocker)
    for k, v in env.items():
        monkeypatch.delenv(k, raising=False) if v is None else monkeypatch.setenv(k, v)
    from rcq import cli

    code = cli.main(["render", "demo", "-D", "res=8", "-D", "spp=1", "-o", str(tmp_path / "out" / "x.exr")])
    assert code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("rcq: error: cannot write the bundled scenes' folder"), line
    assert f"(from ${where})" in line and "set RCQ_SCENES to a writable folder" in line and "-o another" not in line
    assert not (tmp_path / "out").exists()


def test_python_dash_m_rcq_runs_the_command(tmp_path):
    r"""A user whose venv's ``bin/`` is not on PATH (or who wants the interpreter explicit) runs ``python -m
    rcq render demo -o x.png``, as for ``python -m pip``. Before: ``No module named rcq.__main__; 'rcq' is a
    package and cannot be directly executed``, exit 1. Now it is the ``rcq`` command: here ``python -m rcq
    --version`` prints rcq's version line, exit 0 (session 35: the command that needs no render, about 2 s of
    CPU fewer; rcq/__main__.py calls rcq.cli.main whatever the command, and the renders themselves are checked
    in this process by the tests above and below)."""
    from rcq import cli

    proc = subprocess.run([sys.executable, "-m", "rcq", "--version"], capture_output=True, text=True, cwd=tmp_path,
                          timeout=120, env=dict(os.environ, RCQ_SCENES=str(tmp_path / "scenes")))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == cli._versions() and proc.stderr == "", (proc.stdout, proc.stderr)


def test_rcq_version_names_rcq_mitsuba_and_drjit(tmp_path):
    r"""A user filing a bug report runs ``rcq --version``. Before: ``rcq: error: the following arguments are
    required: command``, exit 2 (no version flag). Now one line, ``rcq 0.1.0 (mitsuba 3.9.1, drjit 1.5.0)``
    (the installed distributions' versions), exit 0."""
    from importlib import metadata

    proc = _rcq(["--version"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.decode().strip() == (f"rcq {metadata.version('rcq')} (mitsuba {metadata.version('mitsuba')}, "
                                            f"drjit {metadata.version('drjit')})")


def test_a_file_name_mitsuba_cannot_take_is_refused_with_what_to_do(tmp_path, capsys):
    r"""A user renders a scene from a folder named in Latin-1 (``caf\xe9/``, copied from an old machine),
    writes into one, and, under ``LC_ALL=C`` with Python's UTF-8 mode off (``PYTHONUTF8=0``, as some
    job schedulers run), renders a scene in a UTF-8 folder ``\u00fcn\u00ef/``. Before: ``rcq: error:
    load_file(): incompatible function arguments ...`` (Mitsuba's binding refuses a string that is not
    UTF-8) and ``rcq: error: use write(path: str) for filesystem output; pass e.g. io.BytesIO ...``
    (OpenEXR's). Now, before anything is loaded: the name's bytes and what to do (rename it; or a UTF-8
    locale, PYTHONUTF8=1), exit 2. (The Latin-1 names through rcq.cli.main in this process since session 35:
    the arguments are the same surrogate-escaped strings Python's start makes of them, and checked in
    rcq.cli._main; the locale's case keeps its interpreter, started under LC_ALL=C.)"""
    from rcq import cli

    assert _scenes_here(tmp_path / "cafe") == 0
    src = os.path.join(os.fsencode(tmp_path), b"caf\xe9")
    os.rename(os.fsencode(tmp_path / "cafe"), src)
    latin = os.fsdecode(src)
    capsys.readouterr()
    for args in ([os.path.join(latin, "demo.xml"), "-o", str(tmp_path / "x.exr")],
                 ["demo", "-o", os.path.join(latin, "x.exr")]):
        assert cli.main(["render", *args, "-D", "res=8", "-D", "spp=1"]) == 2
        line = capsys.readouterr().err.strip().splitlines()[-1]
        assert line.startswith("rcq: error: argument b'") and "is not valid UTF-8" in line and "rename" in line, line
    utf = tmp_path / "\u00fcn\u00ef"
    shutil.copytree(latin, utf)
    proc = _rcq(["render", str(utf / "demo.xml"), "-D", "res=8", "-D", "spp=1", "-o", str(tmp_path / "y.exr")],
                tmp_path, LC_ALL="C", LANG="C", PYTHONUTF8="0", PYTHONCOERCECLOCALE="0")
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "is UTF-8 but the locale (ascii) is not" in _last_line(proc) and "LANG=C.UTF-8" in _last_line(proc)
    assert not (tmp_path / "x.exr").exists() and not (tmp_path / "y.exr").exists()


@pytest.mark.parametrize("value", ["nonsense", "scalar_rgb", "cuda_ad_rgb"])
def test_a_variant_from_the_environment_is_named_as_such(tmp_path, monkeypatch, value):
    r"""A user who once put ``export RCQ_VARIANT=...`` in a profile (a typo, ``scalar_rgb``, or
    ``cuda_ad_rgb`` from a GPU machine) runs ``rcq render demo -o x.exr`` without ``--variant`` on a CPU
    machine. Before: ``rcq: error: variant 'nonsense' is not in this Mitsuba build ...`` with nothing
    saying where the variant came from (``--variant``'s help said the default was llvm_ad_rgb, and the
    README named no RCQ_VARIANT); the CUDA case ended in Dr.Jit's ``... initialize this backend.. the
    CUDA backend ...``. Now each says ``(from $RCQ_VARIANT: unset it or give --variant)``, one line, exit
    2; and ``--variant llvm_ad_rgb`` renders (checked with ``nonsense`` alone, review318: the flag is taken
    before $RCQ_VARIANT is read, ``variant or os.environ.get("RCQ_VARIANT")`` in backend.set_variant, the same
    line for every value; a render's subprocess fewer for the two others, 2 s of CPU each; and since session
    35 that render runs in this process, under the same $RCQ_VARIANT: the flag is read at the call, as is the
    variable)."""
    args = ["render", "demo", "-D", "res=8", "-D", "spp=1", "-o", str(tmp_path / "x.exr")]
    proc = _rcq(args, tmp_path, RCQ_VARIANT=value, RCQ_SCENES=str(tmp_path / "scenes"))
    if value.startswith("cuda") and proc.returncode == 0:
        pytest.skip("this machine has a CUDA GPU")
    assert proc.returncode == 2, proc.stderr[-2000:]
    line = _last_line(proc)
    # (a CUDA variant without a GPU is now named as such before Mitsuba is touched: review29)
    assert line.startswith(f"rcq: error: variant {value!r} (from $RCQ_VARIANT: unset it or give --variant)"), line
    if value.startswith("cuda"):
        assert "needs an NVIDIA GPU" in line and "--variant llvm_ad_rgb" in line, line
    assert ".." not in line and len(proc.stderr.decode().strip().splitlines()) == 1, proc.stderr
    if value == "nonsense":
        from rcq import cli

        monkeypatch.setenv("RCQ_VARIANT", value)
        monkeypatch.setenv("RCQ_SCENES", str(tmp_path / "scenes"))
        assert cli.main([*args, "--variant", "llvm_ad_rgb"]) == 0


def test_a_libllvm_path_at_another_library_is_named(tmp_path):
    r"""A user sets ``DRJIT_LIBLLVM_PATH`` to a shared library that is not libLLVM (a slip of the shell's
    completion: ``libLTO.so``, ``libclang.so``; here the C library). Before: Dr.Jit loaded it, printed
    ``detected LLVM version lacks core API``, and rcq ended in ``the LLVM shared library ("libLLVM.so")
    could not be found! Set the DRJIT_LIBLLVM_PATH environment variable ...``. Now, from its ELF soname,
    before Dr.Jit loads it: ``DRJIT_LIBLLVM_PATH='...' is libc.so.6, not libLLVM``, exit 2."""
    import glob

    libc = next(iter(sorted(glob.glob("/usr/lib/x86_64-linux-gnu/libc.so.6") + glob.glob("/lib*/libc.so.6"))), None)
    if libc is None:
        pytest.skip("no libc.so.6 here")
    proc = _rcq(["render", "demo", "-o", str(tmp_path / "x.exr")], tmp_path, DRJIT_LIBLLVM_PATH=libc,
                RCQ_SCENES=str(tmp_path / "scenes"))
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert _last_line(proc).startswith(f"rcq: error: DRJIT_LIBLLVM_PATH={libc!r} is libc.so.6, not libLLVM")


def test_a_checkout_on_pythonpath_says_so_in_one_line(tmp_path):
    r"""A user with rcq installed as a wheel puts its source checkout on ``PYTHONPATH`` (to try an edit)
    and runs ``python -m rcq render demo -o x.exr``. The checkout's rcq/ hides the installed one, and has
    no rcq.plugins. Before: a traceback ending in ``ImportError: rcq is not installed: ... or start Python
    outside the checkout``, advice that changes nothing while PYTHONPATH names it. Now one line (Python's
    ``Error while finding module specification for 'rcq.__main__' (ImportError: ...)``) that says to take
    the checkout off PYTHONPATH (or install it). ``-S`` keeps this test's editable install, whose finder
    precedes PYTHONPATH, out of the way."""
    checkout = tmp_path / "checkout"
    shutil.copytree(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "rcq"),
                    checkout / "rcq", ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run([sys.executable, "-S", "-m", "rcq", "render", "demo", "-o", "x.exr"], capture_output=True,
                          text=True, cwd=tmp_path, timeout=60, env=dict(os.environ, PYTHONPATH=str(checkout)))
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "rcq is not installed" in proc.stderr and "take the checkout off PYTHONPATH" in proc.stderr, proc.stderr


@pytest.mark.parametrize("lib", ["/nonexistent/libLLVM.so.19", LLVM15])
def test_a_refused_libllvm_gives_one_line_without_drjits_about_a_made_up_path(tmp_path, lib):
    r"""A user's ``DRJIT_LIBLLVM_PATH`` names a missing file, or libLLVM 15. Before: rcq's one line came
    after two of Dr.Jit's, ``jit_find_library(): Unable to load "/nonexistent/rcq-refused-old-libLLVM":
    ...`` and ``jitc_llvm_init(): LLVM API initialization failed ..``, naming a path the user never gave
    (rcq's own, set to keep Dr.Jit from loading 15 and aborting). Now stderr is rcq's one line alone."""
    if not os.path.exists(lib) and "nonexistent" not in lib:
        pytest.skip(f"no {lib}")
    proc = _rcq(["render", "demo", "-o", str(tmp_path / "x.exr")], tmp_path, DRJIT_LIBLLVM_PATH=lib,
                RCQ_SCENES=str(tmp_path / "scenes"))
    assert proc.returncode == 2, proc.stderr[-2000:]
    err = proc.stderr.decode().strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rcq: error: DRJIT_LIBLLVM_PATH={lib!r} is "), err
    assert "nonexistent/rcq-" not in proc.stderr.decode()


def test_a_sweep_piped_into_head_stops_quietly(tmp_path):
    r"""A user looks at the start of a sweep's log, ``rcq sweep demo --param f=1,2,4,8 ... | head -1``. Before:
    when ``head`` left, the next line raised BrokenPipeError and rcq said ``rcq: error: [Errno 32] Broken
    pipe``, exit 2, as if the input were bad. Now it stops without a word, exit 141 (128 + SIGPIPE, what a
    shell reports for ``yes | head``); the renders done are kept (a rerun resumes). (24 renders: the sweep
    is still printing when the pipe closes.)"""
    e = dict(os.environ, RCQ_SCENES=str(tmp_path / "scenes"))
    values = ",".join(map(str, range(1, 25)))
    p = subprocess.Popen([RCQ, "sweep", "demo", "--param", f"f={values}", "-D", "res=8", "-D", "spp=1", "-o",
                          str(tmp_path / "sw")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path, env=e)
    first = p.stdout.readline()
    while first and not first.startswith(b"["):  # a loaded machine's "checking the 24 combinations ..." first
        first = p.stdout.readline()
    p.stdout.close()  # head -1 leaves (after the first render's line)
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 141, err
    assert first.startswith(b"[1/24] f-1: ") and err.strip() == "", err


def test_a_bundled_name_whose_copy_differs_says_so(tmp_path, monkeypatch, capsys):
    r"""A user points ``RCQ_SCENES`` at a folder written by an older rcq (its demo.xml another version's:
    here its film 16 pixels wide instead of 512) and runs ``rcq render demo -o x.exr``. Before: the old copy
    was rendered without a word (rcq.scenes keeps a copy that differs, as it keeps a user's edit, and says
    so only in ``rcq scenes``): a 16x16 image the user took for the bundled scene. Now the same render
    comes with one warning naming the copy and what to do (delete it for the bundled one); a copy equal
    to the bundled file renders without one. (In this process since session 35: $RCQ_SCENES is read at the
    call, in rcq.scenes.default_dir; two interpreter starts fewer, about 4 s of CPU.)"""
    from rcq import cli

    folder = tmp_path / "old"
    assert _scenes_here(folder) == 0
    xml = folder / "demo.xml"
    xml.write_text(xml.read_text(encoding="utf-8").replace('name="res" value="512"', 'name="res" value="16"'),
                   encoding="utf-8")
    monkeypatch.setenv("RCQ_SCENES", str(folder))
    args = ["render", "demo", "-D", "spp=1", "-o", str(tmp_path / "x.exr")]
    capsys.readouterr()
    assert cli.main(args) == 0
    out, err = capsys.readouterr()
    assert "at 16x16" in out
    assert err.strip().splitlines()[-1] == (
        f"rcq: warning: {xml} differs from the bundled demo.xml (edited, or written by another "
        "version of rcq into $RCQ_SCENES): rendering that copy; delete it for the bundled one")
    xml.unlink()
    assert cli.main([*args, "-D", "res=8"]) == 0
    assert capsys.readouterr().err.strip() == ""


def test_the_rcq_script_with_a_checkout_on_pythonpath_says_so_in_one_line(tmp_path):
    r"""As above, but the user runs the ``rcq`` command (the console script pip writes: ``from rcq.cli
    import main; sys.exit(main())``). Before: a traceback through the script's import, ending in
    ``ImportError: rcq is not installed: ...``. Now ``rcq: error: rcq is not installed: ... take the checkout
    off PYTHONPATH ...``, one line, exit 2. Here a copy of that script runs under ``-S`` (see above)."""
    checkout = tmp_path / "checkout"
    shutil.copytree(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "rcq"),
                    checkout / "rcq", ignore=shutil.ignore_patterns("__pycache__"))
    script = tmp_path / "bin" / "rcq"
    script.parent.mkdir()
    script.write_text("import sys\nfrom rcq.cli import main\nif __name__ == '__main__':\n    sys.exit(main())\n")
    proc = subprocess.run([sys.executable, "-S", str(script), "render", "demo", "-o", "x.exr"], capture_output=True,
                          text=True, cwd=tmp_path, timeout=60, env=dict(os.environ, PYTHONPATH=str(checkout)))
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("rcq: error: rcq is not installed") and "off PYTHONPATH" in proc.stderr


def test_a_relative_xdg_cache_home_is_ignored(tmp_path, monkeypatch):
    r"""A user's profile sets ``XDG_CACHE_HOME=.cache`` (relative) and they render a bundled scene from two
    project folders. Before: the scenes' data went to ``./.cache/rcq/...`` of each working folder (8 MB of
    grids generated again in every one). The XDG spec calls a relative path invalid, to be ignored: now
    ``~/.cache`` is used, as when it is unset. (In this process since session 35: HOME, XDG_CACHE_HOME and
    the working folder are read at the call, in rcq.scenes.default_dir; two interpreter starts fewer.)"""
    from rcq import cli

    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("XDG_CACHE_HOME", ".cache")
    monkeypatch.delenv("RCQ_SCENES", raising=False)
    for project in ("a", "b"):
        (tmp_path / project).mkdir()
        monkeypatch.chdir(tmp_path / project)
        assert cli.main(["render", "demo", "-D", "res=8", "-D", "spp=1", "-o", "x.exr"]) == 0
        assert (tmp_path / project / "x.exr").is_file()
        assert not (tmp_path / project / ".cache" / "rcq").exists()  # (matplotlib puts its own cache there)
    assert len(list((home / ".cache" / "rcq").glob("scenes-*/data/demo.vol"))) == 1


def test_a_bare_library_name_in_drjit_libllvm_path_is_looked_up_as_the_loader_does(tmp_path, monkeypatch):
    r"""A user sets ``DRJIT_LIBLLVM_PATH=libLLVM.so.19.1``, a bare name, as for ``dlopen`` (Dr.Jit's own
    default is the bare ``libLLVM.so``). Before: ``rcq: error: DRJIT_LIBLLVM_PATH='libLLVM.so.19.1' is not a
    file``, exit 2, though Dr.Jit would have loaded it from the library path. Now rcq looks the name up in
    $LD_LIBRARY_PATH and the loader's folders and renders; a bare name found nowhere is refused, saying
    so, and a bare name of libLLVM 15 is refused by its version. (The two refusals through
    rcq.backend.configure_llvm in this process since session 35, its state and the variable restored after: the
    words are those rcq's one line says, tests/test_review18.py's refusals above check that line end to end; the
    render keeps its interpreter, which loads the library.)"""
    from rcq import backend

    if backend._on_library_path("libLLVM.so.19.1") is None:
        pytest.skip("no libLLVM.so.19.1 on the library path")
    args = ["render", "demo", "-D", "res=8", "-D", "spp=1", "-o", str(tmp_path / "x.exr")]
    scenes = str(tmp_path / "scenes")
    proc = _rcq(args, tmp_path, DRJIT_LIBLLVM_PATH="libLLVM.so.19.1", RCQ_SCENES=scenes)
    assert proc.returncode == 0, proc.stderr[-2000:]
    monkeypatch.setattr(backend, "_STATE", dict(backend._STATE))

    def refused(name):
        monkeypatch.setenv("DRJIT_LIBLLVM_PATH", name)
        assert backend.configure_llvm() is None
        return backend._STATE["problem"]

    assert refused("libLLVM-nosuch.so").startswith(
        "DRJIT_LIBLLVM_PATH='libLLVM-nosuch.so' is not a file (nor on the library path)")
    if backend._on_library_path("libLLVM-15.so.1"):
        assert " is libLLVM 15, " in refused("libLLVM-15.so.1")

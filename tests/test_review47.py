"""Review 47: long runs as a user meets them (sweeps and studies, resuming, output folders, Ctrl-C)."""

import os
import subprocess
import sys

import pytest

#: a sitecustomize that sends this process a SIGINT as MODULE starts to be imported: a Ctrl-C at that moment,
#: deterministically (drjit: inside ``import rcq``; argparse: after it, as the command imports rcq.cli)
_CTRL_C_IN_IMPORT = """
import os, signal, sys

def _hook(event, args):
    if event == "import" and args[0] == "MODULE" and not getattr(_hook, "done", False):
        _hook.done = True
        os.kill(os.getpid(), signal.SIGINT)

sys.addaudithook(_hook)
"""


# slow tier (session 36): [python -m rcq-drjit] and [rcq-argparse]; the default run keeps the Ctrl-C in Dr.Jit's
# import in [rcq-drjit] (the console script) and [import rcq-drjit], the one as rcq.cli imports in
# [python -m rcq-argparse]
@pytest.mark.parametrize(("how", "module"), [pytest.param("python -m rcq", "drjit", marks=pytest.mark.slow),
                                             ("rcq", "drjit"), ("import rcq", "drjit"), ("python -m rcq", "argparse"),
                                             pytest.param("rcq", "argparse", marks=pytest.mark.slow)])
def test_ctrl_c_while_rcq_imports_is_an_interrupt_not_a_crash(tmp_path, how, module):
    """The user starts ``rcq sweep iso ...`` (or ``python -m rcq ...``) and presses Ctrl-C at once, within
    the first 0.6 s, while rcq imports Dr.Jit and Mitsuba. Before: a KeyboardInterrupt traceback and exit -2
    (killed by SIGINT), 9 of 10 Ctrl-C's sent 0.3 to 0.8 s after the start; sent inside Dr.Jit's
    extension init, 'terminate called after throwing nanobind::python_error' and exit -6, or a
    "NameError: name '_drjit_ext' is not defined". Now: the Ctrl-C is held until the imports are done, then
    ``rcq: interrupted: ...`` and exit 130, as for a Ctrl-C later (10 of 10 from 0.15 s on; before 0.1 s the
    Ctrl-C lands in Python's own start-up, the editable install's .pth file, before any code of rcq's). The
    hold lasts until the command's main() starts: a Ctrl-C as rcq.cli is imported, after ``import rcq``
    (1 of 40 Ctrl-C's 2 to 6 s into a sweep on a loaded machine: exit -2 and a traceback ending at the
    console script's ``from rcq.cli import main``), is an interrupt too. A program's ``import rcq`` gets a
    plain KeyboardInterrupt at the end of the import (no abort)."""
    (tmp_path / "sitecustomize.py").write_text(_CTRL_C_IN_IMPORT.replace("MODULE", module))
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    bits = ["bits", "--epsilon", "0.1", "--samples-per-voxel", "1"]
    cmd = {"python -m rcq": [sys.executable, "-m", "rcq", *bits],
           "rcq": [os.path.join(os.path.dirname(sys.executable), "rcq"), *bits],
           "import rcq": [sys.executable, "-c", "import rcq\nprint('imported')"]}[how]
    p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert "terminate called" not in p.stderr and "Fatal Python error" not in p.stderr, p.stderr
    assert "epsilon =" not in p.stdout and "imported" not in p.stdout  # the Ctrl-C is not lost
    if how == "import rcq":
        assert p.returncode == -2 and p.stderr.rstrip().endswith("KeyboardInterrupt"), p.stderr
        assert "drjit" not in p.stderr  # raised after the imports, not inside them
    else:
        assert p.returncode == 130, p.stderr
        assert p.stderr.strip().splitlines() == ["rcq: interrupted: while rcq was starting (nothing done)"], \
            p.stderr


def test_a_sweep_into_a_folder_holding_a_rendered_image_is_not_refused(tmp_path, capsys):
    """The user renders the demo into their output folder (``rcq render demo -D res=16 -o out/demo.exr``,
    which writes demo.exr and demo.png), keeps a notes.json there, then sweeps into the same folder
    (``rcq sweep demo --param f=1,2 -D res=16 -o out``). Before: exit 2, "'out' holds a sweep of (an
    unrecorded scene), not of .../demo.xml; choose another folder or pass --fresh to replace it", though
    the folder held no sweep (any .exr or .json counted as one) and --fresh removed nothing of it. Now the
    sweep runs beside them (exit 0) and leaves demo.exr, demo.png and notes.json byte for byte; a folder
    with a file the sweep would overwrite (an image of the name of one of its images, f-1.exr, or a
    record) is still refused, that file untouched."""
    from rcq.cli import main

    out = tmp_path / "out"
    assert main(["render", "demo", "-D", "res=16", "-o", str(out / "demo.exr")]) == 0
    (out / "notes.json").write_text('{"what": "my notes"}', encoding="utf-8")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    sweep = ["sweep", "demo", "--param", "f=1", "-D", "res=16", "-q", "-o"]
    assert main(sweep + [str(out)]) == 0, capsys.readouterr().err
    assert {n: (out / n).read_bytes() for n in before} == before
    assert (out / "f-1.exr").is_file() and (out / "results.json").is_file()
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "f-1.exr").write_bytes(before["demo.exr"])  # an image of their own under a name the sweep writes
    capsys.readouterr()
    assert main(sweep + [str(theirs)]) == 2
    assert "holds files of a sweep's names (f-1.exr)" in capsys.readouterr().err  # (review89: named)
    assert sorted(p.name for p in theirs.iterdir()) == ["f-1.exr"]
    assert (theirs / "f-1.exr").read_bytes() == before["demo.exr"]


def test_an_exr_cut_short_by_a_full_disk_is_an_error_not_a_file(tmp_path, monkeypatch, capsys):
    """The user renders over an earlier image on a nearly full disk (``rcq render iso -D res=16 -o x.exr``,
    measured on a full 64 KB tmpfs). OpenEXR loses the last buffered bytes as the file closes and says
    nothing: before, a 0-byte x.exr was renamed over the earlier one (its content lost) and only the PNG's
    write failed ('[Errno 28] No space left on device'). Now a written EXR is read back where the disk has
    little space left (under 256 MB, or twice the file), and one cut short is ENOSPC: the earlier x.exr
    stays byte for byte and no temporary file is left. Here OpenEXR's silent loss is imitated (the written
    file cut to 0 bytes) and the disk is taken as nearly full."""
    import types

    import OpenEXR

    from rcq.cli import main
    from rcq.io import images

    class File:
        def __init__(self, *args, **kw):
            self._f = OpenEXR.File(*args, **kw)
            self._writing = len(args) == 2

        def __enter__(self):
            self._f.__enter__()
            return self

        def __exit__(self, *exc):
            return self._f.__exit__(*exc)

        def write(self, path):
            self._f.write(path)
            os.truncate(path, 0)  # what a full disk left of a 16x16 render's EXR

        def __getattr__(self, name):
            return getattr(self._f, name)

    fake = types.ModuleType("OpenEXR")
    fake.__dict__.update({k: getattr(OpenEXR, k) for k in dir(OpenEXR) if not k.startswith("__")}, File=File)
    monkeypatch.setitem(sys.modules, "OpenEXR", fake)
    monkeypatch.setattr(images, "LOW_SPACE_BYTES", 1 << 62)
    (tmp_path / "x.exr").write_bytes(b"the earlier render")
    assert main(["render", "iso", "-D", "res=16", "-o", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and "x.exr" in err, err
    assert (tmp_path / "x.exr").read_bytes() == b"the earlier render"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.exr"]


def test_a_full_disk_names_the_output_and_what_to_do(tmp_path, monkeypatch, capsys):
    """The user's disk is full and they start a sweep (or compare, precision, scenes, render to a PNG) into
    it: ``rcq sweep iso --param f=1,2 -D res=16 -o full/s`` (measured on a full 64 KB tmpfs). Before, each
    said ``rcq: error: [Errno 28] No space left on device`` alone (the write that failed names no file: the
    close of a JSON or PNG). Now ``rcq: error: no space left on the device of 'full/s'; free some space and
    run the same command again`` (the file where the error names one, else -o). Here the sweep's first
    write (its manifest) fails as on the full disk: the close of the file raises ENOSPC."""
    import errno
    import json

    from rcq.cli import main

    def full(*args, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")  # no file name, as a close's error has none

    monkeypatch.setattr(json, "dump", full)
    out = tmp_path / "full" / "s"
    assert main(["sweep", "iso", "--param", "f=1,2", "-D", "res=16", "-q", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rcq: error: no space left on the device of {str(out)!r}; free some space and run the same "
                   "command again"], err


@pytest.mark.parametrize("below", ["", "sub"])
def test_an_output_through_a_dangling_symlink_says_so(tmp_path, capsys, below):
    """The user's output folder is a symbolic link to a folder on a disk that is not mounted (or was
    removed): ``ln -s /mnt/results out; rcq sweep iso --param f=1,2 -D res=8 -o out`` (or ``-o out/sub``).
    Before: "cannot make the output folder 'out': a file of that name (or of a folder above it) is in the
    way; give -o another path" (for out/sub: "No such file or directory: 'out/sub'"), though no file was in
    the way. Now: "cannot reach 'out': 'out' is a symbolic link to '.../missing', which does not exist;
    make that folder, or give another path" (exit 2)."""
    from rcq.cli import main

    link = tmp_path / "out"
    link.symlink_to(tmp_path / "missing")
    out = os.path.join(str(link), below) if below else str(link)
    assert main(["sweep", "iso", "--param", "f=1,2", "-D", "res=8", "-q", "-o", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"rcq: error: cannot reach {out!r}: {str(link)!r} is a symbolic link to "
                   f"{str(tmp_path / 'missing')!r}, which does not exist; make that folder, or give another path")
    assert not (tmp_path / "missing").exists()


def test_a_second_sweep_into_a_folder_in_use_is_refused_before_its_check(tmp_path, capsys, monkeypatch):
    """The user starts a sweep, then by mistake the same one again in another terminal, into the same
    folder. Before: the second checked every combination first (the scene loaded once per combination: 7-8 s
    here for 4, minutes for a large sweep) and only then said "another rcq sweep is writing into 'two'".
    Now the folder's lock is taken before the check where the folder exists: the refusal comes at once,
    nothing checked or written. Here the first sweep's lock is held by this process."""
    from rcq.analysis import sweep
    from rcq.cli import main
    from rcq.io import images

    out = tmp_path / "two"
    out.mkdir()
    first = images.FolderLock("sweep")
    first.take(str(out))
    checked = []
    monkeypatch.setattr(sweep, "validate", lambda *a, **k: checked.append(a) or {})
    try:
        assert main(["sweep", "iso", "--param", "f=1,2", "-D", "res=8", "-q", "-o", str(out)]) == 2
    finally:
        first.release()
    assert "another rcq sweep is writing into" in capsys.readouterr().err
    assert checked == [] and list(out.iterdir()) == []


@pytest.mark.parametrize("command", ["sweep", "study"])
def test_help_names_the_folder_it_speaks_of(command, capsys):
    """``rcq sweep --help`` and ``rcq study --help``: their --fresh said "replace what DIR holds" and "in
    DIR/.sections", but -o was shown as ``-o OUTPUT, --output OUTPUT``: no DIR anywhere (and the sweep's
    --fresh removes the sweep's own files only, not what the folder holds). Now -o is ``-o DIR``, and the
    sweep's --fresh says what it removes and that other files stay."""
    from rcq.cli import main

    assert main([command, "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "-o DIR, --output DIR" in text and "OUTPUT" not in text
    if command == "sweep":
        assert "other files stay" in text


_SPAWNED = """
import multiprocessing as mp


def child(q):
    import signal

    import rcq.errors

    q.put((rcq.errors.sigint_held.kept is not None, signal.getsignal(signal.SIGINT) is signal.default_int_handler))


if __name__ == "__main__":
    import rcq  # noqa: F401  (the command's own import)

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=child, args=(q,))
    p.start()
    print(q.get())
    p.join()
"""


def test_a_process_spawned_by_the_command_keeps_its_own_ctrl_c(tmp_path):
    """A process that multiprocessing's spawn starts from the ``rcq`` command (as Dask's local workers of
    ``--workers`` are) runs the command's script again as ``__mp_main__``, importing rcq, and never calls
    main(). The Ctrl-C hold of the command's start (test above) took it for the command and kept SIGINT held
    in it for good; now it is not the command: its ``import rcq`` puts Python's handler back."""
    script = tmp_path / "rcq"  # a main script named as the console script is
    script.write_text(_SPAWNED, encoding="utf-8")
    p = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "(False, True)", p.stdout


def test_a_study_into_a_folder_holding_the_users_index_html_is_refused(tmp_path, capsys):
    """The user publishes the report into their web folder: ``rcq study -o site --quick``, where
    site/index.html is their own page. Before: the study ran and wrote its page over site/index.html
    without a word (only a sweep.json or results.json there was refused). Now it is refused at once, exit 2,
    'holds an index.html that is not a study's', the page byte for byte and nothing written; a study's own
    folder (with its .sections/) is resumed as before."""
    from rcq.cli import main

    site = tmp_path / "site"
    site.mkdir()
    (site / "index.html").write_text("<p>my page</p>", encoding="utf-8")
    assert main(["study", "-o", str(site), "--quick", "-q"]) == 2
    assert "holds an index.html that is not a study's" in capsys.readouterr().err
    assert sorted(p.name for p in site.iterdir()) == ["index.html"]
    assert (site / "index.html").read_text(encoding="utf-8") == "<p>my page</p>"

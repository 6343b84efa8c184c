"""The wheel works: built from this checkout, installed into a fresh virtual
environment, and used from a folder outside the checkout.

Marked ``wheel``: part of the default run, left out with ``-m 'not wheel'``;
the wheel's ``rcq study --quick`` is marked ``slow`` as well (opt-in: ``-m slow``). It needs
``python3 -m venv``; the wheel is installed without its dependencies, which
come from the running environment's site-packages (``run.sh test`` installs
them into ``.venv-test`` from the pins).
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.wheel

# The tree to build: the one this test file belongs to (building is what is tested here).
CHECKOUT = Path(__file__).resolve().parents[1]
IGNORE = shutil.ignore_patterns(".git", ".venv*", "build", "dist", "out", "*.egg-info", "__pycache__",
                                ".pytest_cache", ".ruff_cache", ".hypothesis", "data")


def _run(argv, cwd, env=None, timeout=600):
    proc = subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{argv} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


#: The source tree's folders and the packages they install as (pyproject.toml's package-dir).
SOURCES = (("rcq", "rcq"), ("plugins", "rcq.plugins"), ("scenes", "rcq.scenes"))
#: argv[1:]: module names. Prints rcq.scenes' file, then each module imported, then each one's file.
IMPORT_ALL = """import importlib, sys
import rcq
rcq.set_variant("llvm_ad_rgb")
import rcq.scenes
mods = [importlib.import_module(m) for m in sys.argv[1:]]
print(rcq.scenes.__file__, *(m.__name__ for m in mods), *(m.__file__ for m in mods), sep="\\n")
"""


def _modules() -> list[str]:
    """Every module of the source tree, by the name the wheel installs it as (not ``__main__``, which runs)."""
    out = []
    for folder, package in SOURCES:
        for f in sorted((CHECKOUT / folder).rglob("*.py")):
            parts = [p for p in f.relative_to(CHECKOUT / folder).with_suffix("").parts if p != "__init__"]
            if parts[-1:] != ["__main__"]:
                out.append(".".join([package, *parts]))
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv folder, its environment): a wheel of the checkout installed, non-editable, into a fresh venv."""
    if not (CHECKOUT / "pyproject.toml").is_file():
        pytest.skip("no source tree to build a wheel from")
    try:
        import ensurepip  # noqa: F401
    except ImportError:
        pytest.skip("python3 -m venv needs ensurepip (Debian: apt-get install python3-venv)")
    tmp = tmp_path_factory.mktemp("wheel")
    # A copy, so the build writes nothing into the checkout and a stale build/lib cannot leak into the wheel.
    src = tmp / "src"
    shutil.copytree(CHECKOUT, src, ignore=IGNORE)
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", tmp / "dist", src], tmp)
    (wheel,) = (tmp / "dist").glob("rcq-*.whl")
    venv = tmp / "venv"
    # A venv without pip of its own, the wheel installed into it by this environment's pip (``--python``):
    # the same files installed, without ensurepip's copy of pip (9.3 s of CPU before, 2.2 s now, for the
    # venv and the install together).
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp)
    py = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--disable-pip-version-check", "--no-deps",
          wheel], tmp)
    # The pinned dependencies are this environment's (run.sh's .venv-test installs them from pyproject.toml's
    # pins, so that resolution is tested there): its site-packages after the new venv's own, on sys.path by
    # a .pth file (a plain path line: the folder's own .pth files, an editable rcq's finder among them, are
    # not run), so the wheel's rcq comes first (asserted below). Installing them afresh took 2 minutes.
    (site_dir,) = _run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp).stdout.split()
    deps = [p for p in site.getsitepackages() if os.path.isdir(p)]
    Path(site_dir, "rcq-test-deps.pth").write_text("".join(f"{p}\n" for p in deps), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RCQ_SCENES", "VIRTUAL_ENV")}
    env["XDG_CACHE_HOME"] = str(tmp / "cache")  # the scenes' data made afresh, in a per-user cache
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return venv, env, src


def test_wheel_commands_from_outside_the_checkout(installed, tmp_path):
    venv, env, _ = installed
    rcq = venv / "bin" / "rcq"
    # One process: where the package is, and every module of the source tree imported from the wheel (a
    # subpackage left out of pyproject.toml's list, which the whole study below found only by running); then, in
    # the same process (session 37: one Python start fewer; the console script itself runs ``rcq scene`` below),
    # the wheel's ``rcq scenes``
    mods = _modules()
    then_scenes = (IMPORT_ALL + "print('-- rcq scenes --')\nfrom rcq import cli\n"
                   "raise SystemExit(cli.main(['scenes']))\n")
    lines = _run([venv / "bin" / "python", "-c", then_scenes, *mods], tmp_path, env).stdout.splitlines()
    at = lines.index("-- rcq scenes --")
    (where, *imported), out = lines[:at], "\n".join(lines[at + 1:])
    assert where.startswith(str(venv)), where  # the installed package, not a source tree
    names, files = imported[:len(mods)], imported[len(mods):]
    assert len(mods) > 60 and names == mods and len(files) == len(mods), sorted(set(mods) ^ set(names))
    assert all(f.startswith(str(venv)) for f in files), files

    cache = Path(env["XDG_CACHE_HOME"]) / "rcq"
    (folder,) = cache.glob("scenes-*")
    assert str(folder) in out
    assert sorted(p.name for p in (folder / "data").glob("*.vol")) == [
        f"{g}.vol" for g in sorted(("absorb", "demo", "fog", "iso", "layers", "mni", "selfocc"))]
    assert (folder / "demo.xml").is_file()

    # a scan, with a bundled preset (package data of rcq.scan): image and scene file
    import nibabel  # one of the dependencies the venv sees (the installed fixture)

    scan = Path(nibabel.__file__).parent / "tests" / "data" / "anatomical.nii"
    _run([rcq, "scene", scan, "-o", "scan/scene.xml", "--preset", "ct-bone"], tmp_path, env)
    assert (tmp_path / "scan" / "data" / "scene.vol").is_file()


# slow tier (session 34; three of the test's six rcq processes, two that render, of its 20 s cold): the default
# run keeps the wheel's commands from outside the checkout in
# tests/test_wheel.py::test_wheel_commands_from_outside_the_checkout (every module imported from the wheel,
# ``rcq scenes`` making the scenes' data, a preset of rcq.scan's package data by ``rcq scene``), and ``rcq scenes
# -o`` in tests/test_review12.py::test_a_bundled_scenes_name_works_beside_a_folder_of_that_name
@pytest.mark.slow
def test_wheel_renders_from_outside_the_checkout(installed, tmp_path):
    """``rcq scenes -o`` and ``rcq render`` from the wheel: a bundled scene by name, and a scan with a bundled
    preset."""
    import nibabel  # one of the dependencies the venv sees (the installed fixture)

    venv, env, _ = installed
    rcq = venv / "bin" / "rcq"
    # -o DIR: the XMLs and their data side by side (review317: rendering one of them as a file path, one rcq
    # process more, is left to tests/test_review12.py's in-process ``rcq scenes -o mine`` and ``rcq render
    # demo.xml`` there: the wheel's code is what every module's import checks; session 34: this process too)
    _run([rcq, "scenes", "-o", "mine"], tmp_path, env)
    assert (tmp_path / "mine" / "data" / "absorb.vol").is_file() and (tmp_path / "mine" / "absorb.xml").is_file()
    _run([rcq, "render", "demo", "-o", "x.exr", "-D", "res=32", "--spp", "1"], tmp_path, env)
    assert (tmp_path / "x.exr").stat().st_size > 0 and (tmp_path / "x.png").stat().st_size > 0
    scan = Path(nibabel.__file__).parent / "tests" / "data" / "anatomical.nii"
    _run([rcq, "render", scan, "-o", "scan.png", "--preset", "mr-t1-brain", "--res", "16"], tmp_path, env)
    assert (tmp_path / "scan.png").stat().st_size > 0



@pytest.mark.slow
def test_wheel_runs_the_quick_study(installed, tmp_path):
    """``rcq study --quick`` from the wheel (opt-in, ``-m slow``: the whole quick study, 50 to 150 s of a
    2-core machine). The default run keeps what it covered: the wheel's modules (every one imported from
    the wheel above), its scenes and their data made in a fresh cache (above, the MNI scan's mni.vol among
    them), and the quick study itself run by ``tests/test_study.py::test_quick_study`` on the rcq under
    test, which ``run.sh test`` installs from a wheel of this tree (not editable)."""
    venv, env, _ = installed
    _run([venv / "bin" / "rcq", "study", "--quick", "-o", "study"], tmp_path, env)
    assert (tmp_path / "study" / "index.html").stat().st_size > 0
    assert (tmp_path / "study" / "results.json").stat().st_size > 0
    page = (tmp_path / "study" / "index.html").read_text(encoding="utf-8")
    assert "(unavailable)" not in page  # the MNI scan was made


def test_a_bare_checkout_says_it_is_not_installed(installed):
    """From a source tree (here the copy that was built), ``import rcq`` finds the tree's rcq/, which has
    no rcq.plugins: the error says to install, not to install libLLVM."""
    venv, env, src = installed
    proc = subprocess.run([venv / "bin" / "python", "-c", "import rcq"], cwd=src, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    # review237: this venv has rcq installed (the wheel), which the tree's rcq/ hides: said so, not "not installed"
    assert "hides the rcq installed at" in proc.stderr and "pip install" in proc.stderr, proc.stderr
    assert "libLLVM" not in proc.stderr

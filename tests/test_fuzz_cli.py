"""Fuzz the command line: random sub-commands, options, -D values and file contents.

Every case must end in exit 0, 1 or 2, with at most one line on stderr from
rcq, never a traceback (an exception out of ``cli.main``), a signal or a hang.
In-process cases (hypothesis, small images, few examples) plus a handful run
as separate processes, where a signal (SIGFPE, SIGABRT) would show as a
negative exit status.
"""

import contextlib
import io as _io
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rcq import cli
from rcq.io.scene import scene_defaults
from tests.conftest import scene_path

BUNDLED = ["absorb", "iso", "demo", "layers", "fog", "selfocc"]
D_NAMES = ["res", "spp", "f", "order", "shading", "scale", "integrator", "nosuch", "lo", "hi", "res "]
D_VALUES = ["0", "1", "3", "8", "-1", "abc", "1.5", "", "nan", "1e3", "post", "pre", "phong", "none",
            "volpath", "raycast", "0.5", "70", "$res"]
OPTION_NAMES = ["samples_per_voxel", "order", "shading", "termination", "tf", "accumulation_bits", "jitter",
                "storage_bits", "interpolation", "sampels", "opacity_aov"]
OPTION_VALUES = ["0", "1", "4", "100", "-2", "true", "maybe", "pre", "post", "phong", "goss", "linear", "0.999",
                 "1.5", "x.json", "16"]
AN_XML = ("<scene version='3.0.0'><default name='res' value='8'/><integrator type='raycast'/>"
          "<sensor type='perspective'><film type='hdrfilm'><integer name='width' value='$res'/>"
          "<integer name='height' value='$res'/></film></sensor></scene>")


def _user_scene(folder: str, kind: int, junk: str) -> str:
    """A scene file of the user's: absorb.xml and its grid, mutated in one of several ways."""
    os.makedirs(os.path.join(folder, "data"), exist_ok=True)
    text = open(scene_path("absorb.xml"), encoding="utf-8").read()
    shutil.copy(scene_path("data/absorb.vol"), os.path.join(folder, "data", "absorb.vol"))
    path = os.path.join(folder, "mine.xml")
    if kind == 0:
        text = ""
    elif kind == 1:
        text = text[: len(text) // 2]  # truncated XML
    elif kind == 2:
        text = text.replace('value="40"', f'value="{junk}"')  # the fov
    elif kind == 3:
        text = text.replace("data/absorb.vol", "data/none.vol")
    elif kind == 4:
        with open(os.path.join(folder, "data", "absorb.vol"), "r+b") as fh:
            fh.truncate(100 + len(junk))  # a grid cut short
    elif kind == 5:
        with open(os.path.join(folder, "data", "absorb.vol"), "r+b") as fh:
            fh.write(junk.encode()[:48].ljust(8, b"\0"))  # a header overwritten
    elif kind == 6:
        text = AN_XML  # no shape, no medium
    elif kind == 7:
        text = junk
    elif kind == 8:
        text = text.replace('<default name="spp" value="4"/>', f'<default name="spp" value="{len(junk) % 3}"/>')
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
    return path


@st.composite
def command_lines(draw):
    # One uniform generator per case, seeded by hypothesis: its own draws favour the first and last choices
    # (here, the bad ones), and most cases should get past the first check to reach the renders.
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))

    def pick(good, bad=(), p_bad=0.12):
        return rng.choice(list(bad) if bad and rng.random() < p_bad else list(good))

    tmp = tempfile.mkdtemp(prefix="rcq-fuzz-")
    cmd = pick(["render"] * 5 + ["sweep"] * 3 + ["bits", "compare", "precision"], ["study", "nosuch"], 0.1)
    if rng.random() < 0.25:
        scene = _user_scene(tmp, rng.randrange(9), draw(st.text(max_size=30)))
        declared = ["spp", "scale"]
    else:
        scene = pick(BUNDLED, ["/nonexistent/scene.xml", "nosuch"], 0.05)
        declared = [n for n in scene_defaults(scene_path(scene + ".xml")) if n != "res"] if scene in BUNDLED else []
    defines = []
    for _ in range(rng.randrange(3)):
        name = pick(declared or ["spp"], ["nosuch", "res ", "integrator", "scale", "lo"])
        good = {"spp": ["1", "2"], "f": ["1", "2", "0.5"], "order": ["post", "pre"], "shading": ["none", "phong"],
                "scale": ["1", "4"], "integrator": ["raycast", "volpath"]}.get(name, ["1", "70", "none"])
        defines.append(f"{name}={pick(good, D_VALUES, 0.2)}")
    defines.append("res=" + pick(["4", "8", "12"], ["0", "-1", "abc", "1.5", "", "100000"], 0.08))
    dargs = [a for d in defines for a in ("-D", d)]
    if rng.random() < 0.04:
        dargs += ["-D", "junk"]
    extra = []
    if rng.random() < 0.4:
        extra += ["--spp", pick(["1", "2"], ["0", "-4", "x"])]
    if rng.random() < 0.2:
        extra += ["-t", pick(["1", "2"], ["0", "many"])]
    opts = [f"{pick(OPTION_NAMES[:8], ['sampels', 'opacity_aov'])}={rng.choice(OPTION_VALUES)}"
            for _ in range(rng.choice([0, 0, 1, 2]))]
    if cmd == "render":
        out = pick(["x.exr"], ["x.png", "x.jpg", "noext", "no/such/dir/x.exr", "."], 0.1)
        argv = ["render", scene, "-o", os.path.join(tmp, out), *dargs, *extra]
        argv += [a for o in opts for a in ("--raycast", o)]
    elif cmd == "sweep":
        params = []
        for _ in range(rng.choice([1, 1, 2])):
            name = pick(["samples_per_voxel", "termination", "spp"] + declared, ["typo", "order", "tf", "scale"])
            vals = [pick(["1", "2", "0.5", "none", "0.01"], OPTION_VALUES + ["0"], 0.2)
                    for _ in range(rng.choice([1, 2]))]
            params += ["--param", f"{name}={','.join(vals)}"]
        argv = ["sweep", scene, "-o", os.path.join(tmp, "sw"), *params, *dargs, *extra]
    elif cmd == "bits":
        nums = [str(draw(st.floats(allow_nan=True, allow_infinity=True))), "x", "0", "-1", "0.01", "2", "0.5"]
        argv = ["bits"] + [a for flag in ("--epsilon", "--samples-per-voxel") if rng.random() < 0.9
                           for a in (flag, rng.choice(nums))]
    elif cmd == "compare":  # only what is refused before its renders start (a run takes seconds)
        argv = ["compare", rng.choice(["demo", "iso", "/nonexistent.xml"]), "-o",
                os.path.join(tmp, "c"), "--res", rng.choice(["0", "-3", "x", "8"]), *dargs]
    elif cmd == "precision":  # scenes without a fog default, or bad rates
        argv = ["precision", rng.choice(["iso", "absorb", "nosuch", scene]), "-o", os.path.join(tmp, "p")]
        argv += ["--samples-per-voxel", rng.choice(["0", "-1", "x", "100"])]
    elif cmd == "study":
        argv = ["study"] + rng.choice([[], ["--quick"], ["-o"], ["--nosuch"]])
        argv += ["-t", "0"] if argv[-1] != "-o" else []
    else:
        argv = [cmd, *extra]
    return tmp, argv


def run_in_process(argv):
    err, out = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = cli.main(argv)  # an exception escaping here is the traceback a user would see
    return rc, err.getvalue()


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck), database=None)
@given(command_lines())
def test_fuzz_cli_in_process(case):
    tmp, argv = case
    try:
        t0 = time.perf_counter()
        rc, err = run_in_process(argv)
        assert rc in (0, 1, 2), (argv, rc, err)
        # rcq's own warnings (a TF that shows nothing of the data, ...) are lines of their own
        lines = [ln for ln in err.strip().splitlines() if not ln.startswith("rcq: warning: ")]
        assert len(lines) <= 1, (argv, err)
        if rc == 2:
            assert lines and lines[0].startswith("rcq: error: ") and len(lines[0]) > 20, (argv, err)
        assert "Traceback" not in err
        assert time.perf_counter() - t0 < 30, argv  # no hang (the slowest legal case renders 12² images)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


SUBPROCESS_CASES = [
    ["render", "absorb", "-D", "spp=0", "-D", "res=8"],  # was SIGFPE (exit 136)
    ["sweep", "iso", "--param", "spp=1,0", "-D", "res=8"],  # was SIGFPE after a partial folder
    ["render", "demo", "-D", "nosuch=3"],
    ["render", "absorb", "-D", "res=100000"],
    ["render", "GARBAGE"],
    ["render", "absorb", "-D", "res=8", "--raycast", "tf=linear"],
]


#: ``python -m rcq.cli ARGV`` for each ARGV of the JSON list argv[1], one after the other in this one process, as
#: ``-m`` runs it (runpy, ``rcq.cli`` as ``__main__``); each case's stdout and stderr caught at their file
#: descriptors (C++ output from Mitsuba and Dr.Jit included). Its own stdout: one JSON line [argv] before each
#: case (a signal then names the case it killed) and [exit status, stdout, stderr] after it.
BATCH = """import json, os, runpy, sys, tempfile
for argv in json.loads(sys.argv[1]):
    print(json.dumps([argv]), flush=True)
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        sys.argv = ["rcq", *argv]
        try:
            runpy.run_module("rcq.cli", run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, old in zip((1, 2), saved):
                os.dup2(old, fd)
                os.close(old)
        out.seek(0)
        err.seek(0)
        print(json.dumps([code, out.read().decode(), err.read().decode()]), flush=True)
"""


def test_fuzz_cli_subprocess(tmp_path):
    """The cases below in one process of their own (BATCH), not one each: a signal (SIGFPE, SIGABRT) in any
    of them still ends it with a negative status, which fails here, naming the case; what the process writes
    outside the cases (Dr.Jit's or Mitsuba's messages at exit) must be nothing. Eight processes took 122 s
    on a 2-core machine at a load of 7 to 10 (the Python, Mitsuba and rcq imports, each time); this one 29 s
    in the same pytest run (23 s alone)."""
    garbage = tmp_path / "garbage.xml"
    garbage.write_bytes(os.urandom(300))
    refused = []
    for argv in SUBPROCESS_CASES:
        argv = [str(garbage) if a == "GARBAGE" else a for a in argv]
        out = str(tmp_path / ("sw" if argv[0] == "sweep" else "x.exr"))
        refused.append(([*argv, "-o", out], out))
    # And a run that succeeds leaves stderr empty (no stray warnings from Mitsuba or Dr.Jit); -t 1 last, as it
    # keeps the process's thread count at 1.
    succeed = [["sweep", "iso", "--param", "samples_per_voxel=1,2", "-D", "res=8", "-o", str(tmp_path / "ok")],
               ["render", "absorb", "-D", "res=8", "-t", "1", "-o", str(tmp_path / "ok.exr")]]
    cases = [a for a, _ in refused] + succeed
    proc = subprocess.run([sys.executable, "-c", BATCH, json.dumps(cases)], capture_output=True, text=True,
                          timeout=600, cwd=tmp_path)
    lines = [json.loads(ln) for ln in proc.stdout.splitlines()]
    started = [ln[0] for ln in lines[0::2]]
    assert proc.returncode == 0 and proc.stderr == "", (started[-1:], proc.returncode, proc.stderr)
    assert started == cases and len(lines) == 2 * len(cases), lines
    results = lines[1::2]
    for (argv, out), (code, _, err) in zip(refused, results, strict=False):
        assert code == 2, (argv, code, err)  # not -8 (SIGFPE) or -6: the process would have ended
        err_lines = err.strip().splitlines()
        assert len(err_lines) == 1 and err_lines[0].startswith("rcq: error: "), (argv, err)
        assert not os.path.exists(out), argv  # refused before anything was written
    for argv, (code, _, err) in zip(succeed, results[len(refused):], strict=True):
        assert code == 0 and err == "", (argv, err)

"""Review 47: long runs as a user meets them (sweeps and studies, resuming, output folders, Ctrl-C)."""

import os
import subprocess
import sys

import pytest

#: a sitecustomize that sends this process a SIGINT as Dr.Jit starts to be imported (inside ``import rcq``):
#: a Ctrl-C at that moment, deterministically
_CTRL_C_IN_IMPORT = """
import os, signal, sys

def _hook(event, args):
    if event == "import" and args[0] == "drjit" and not getattr(_hook, "done", False):
        _hook.done = True
        os.kill(os.getpid(), signal.SIGINT)

sys.addaudithook(_hook)
"""


@pytest.mark.parametrize("how", ["python -m rcq", "rcq", "import rcq"])
def test_ctrl_c_while_rcq_imports_is_an_interrupt_not_a_crash(tmp_path, how):
    """The user starts ``rcq sweep iso ...`` (or ``python -m rcq ...``) and presses Ctrl-C at once, within
    the first 0.6 s, while rcq imports Dr.Jit and Mitsuba. Before: a KeyboardInterrupt traceback and exit -2
    (killed by SIGINT), 9 of 10 Ctrl-C's sent 0.3 to 0.8 s after the start; sent inside Dr.Jit's
    extension init, 'terminate called after throwing nanobind::python_error' and exit -6, or a
    "NameError: name '_drjit_ext' is not defined". Now: the Ctrl-C is held until the imports are done, then
    ``rcq: interrupted: ...`` and exit 130, as for a Ctrl-C later (10 of 10 from 0.15 s on; before 0.1 s the
    Ctrl-C lands in Python's own start-up, the editable install's .pth file, before any code of rcq's). A
    program's ``import rcq`` gets a plain KeyboardInterrupt at the end of the import (no abort)."""
    (tmp_path / "sitecustomize.py").write_text(_CTRL_C_IN_IMPORT)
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

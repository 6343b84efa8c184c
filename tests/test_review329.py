"""Session 36: a Ctrl-C whose KeyboardInterrupt is lost still ends the command.

Stop 36's CI run: ``rcq study -o DIR --quick`` (the README's exit-code row, tests/test_cli_errors.py) got its
SIGINT 0.2 s into its first section and ran to its end, exit 0, nothing on stderr. Not reproduced here in 450
tries (subprocesses under load, cold and warm kernel caches, in-process SIGINTs at random moments, and a
KeyboardInterrupt injected at random Python calls); a child started with SIGINT ignored shows the same (exit 0,
nothing said), which tests/conftest.py's ``_sigint_as_found`` now rules out between tests. One known way to lose
it: Python raises a SIGINT's KeyboardInterrupt at the main thread's next bytecode, and where that is Python code
called by C code that clears the error (``PyObject_HasAttr`` on a Python ``__getattr__``, ``PyDict_GetItem`` on a
Python ``__eq__``), it is gone without a word. rcq.cli's signal watcher (the wakeup fd: it sees every signal that
reached Python's handler) now notes it, and a noted signal not seen raised (rcq.errors.interruption) within
``interrupt_kept.UNSEEN_S`` is raised again at the next safe point (a render's start or end, a progress step).
"""

import os
import signal
import time

import pytest

from rcq import cli
from rcq.analysis import sweep
from rcq.errors import interrupt_kept
from tests.conftest import scene_path


def _swallowing_once(monkeypatch, signum):
    """The sweep's first combination starts with ``signum`` sent to this process and its exception lost, as C
    code that clears an error loses it; then waits past UNSEEN_S, so that the next safe point is past it."""
    real, calls = sweep.render_combination, []

    def first_swallowed(spec):
        if not calls:
            calls.append(spec)
            try:
                os.kill(os.getpid(), signum)
                time.sleep(5)  # (the handler's exception lands here at once)
            except KeyboardInterrupt:  # (rcq's SIGTERM handler raises a KeyboardInterrupt too)
                calls.append("lost")
            deadline = time.monotonic() + 30  # the watcher thread notes it (at once, or later on a loaded machine)
            while interrupt_kept.signalled is None and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(interrupt_kept.UNSEEN_S + 0.1)
        return real(spec)

    monkeypatch.setattr(sweep, "render_combination", first_swallowed)
    return calls


@pytest.mark.parametrize("signum,code,said", [(signal.SIGINT, 130, "rcq: interrupted"),
                                              (signal.SIGTERM, 143, "rcq: terminated")])
def test_a_lost_keyboardinterrupt_is_raised_again_at_the_next_render(monkeypatch, tmp_path, capsys, signum, code,
                                                                      said):
    # Before: the sweep rendered its 3 settings and returned 0 (the exception lost in first_swallowed).
    calls = _swallowing_once(monkeypatch, signum)
    rc = cli.main(["sweep", scene_path("demo.xml"), "--param", "f=1,2,3", "-D", "res=8", "--spp", "1", "-o",
                   str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert calls[1:] == ["lost"]  # (the signal's exception was raised, and lost, inside the first combination)
    assert rc == code, err
    assert err.strip().splitlines()[-1].startswith(said), err
    assert interrupt_kept.signalled is None and signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_keyboardinterrupt_seen_is_not_raised_twice(monkeypatch, tmp_path, capsys):
    # A Ctrl-C raised and handled as it should be (the sweep says what it kept) leaves nothing noted: a second
    # command in the same process runs to its end. (Session 37: each setting timed by one warm render, not
    # sweep.more_warm's 3 or more, for the default run's time: the command's end is checked, not its times.)
    monkeypatch.setattr(sweep, "WARM_MAX", 1)
    real = sweep.render_combination

    def interrupted(spec):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(5)
        return real(spec)

    monkeypatch.setattr(sweep, "render_combination", interrupted)
    argv = ["sweep", scene_path("demo.xml"), "--param", "f=1,2", "-D", "res=8", "--spp", "1", "-o"]
    assert cli.main(argv + [str(tmp_path / "a")]) == 130
    monkeypatch.setattr(sweep, "render_combination", real)
    time.sleep(interrupt_kept.UNSEEN_S + 0.1)  # (a note the watcher made after the command ended would show now)
    assert cli.main(argv + [str(tmp_path / "b")]) == 0, capsys.readouterr().err

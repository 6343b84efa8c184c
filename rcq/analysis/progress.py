"""Progress bars for long work (tqdm), on stderr, only where a person watches.

Bars are off unless :func:`configure` turns them on: the CLI does so when
stderr is a terminal and ``--quiet`` is not given, so a pipe, a log file or a
test sees no bar. One bar is drawn at a time: a bar opened while another is
open (a comparison inside the study's section) stays silent, the outer one
counts. Lines (``progress`` callables elsewhere) go through :func:`say`,
which keeps them from tearing a bar that is being drawn.

Where there is no bar but ``configure(..., lines=True)`` (the CLI, stderr
not a terminal, no ``--quiet``: a pipe, a CI log), the outermost bar says a
plain line on stderr instead, at most every :data:`LINE_EVERY` seconds, as
it steps: ``rcq: [3/9] reference: 12 renders, 40 s`` (review50: a
``rcq study --quick`` section ran 100-150 s with no line in a CI log). A step
that takes longer (one long render) gets a heartbeat line from a daemon thread,
``rcq: [3/9] reference: 3 renders, 47 s (working on the next)``, once no line
was said for LINE_EVERY seconds (it said nothing until the step ended).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time

_enabled = False
_lines = False
LINE_EVERY = 20.0  # seconds between the plain lines said where there is no bar
_clock = time.monotonic  # a test's fake clock replaces it
_open = 0
_bars: list = []  # the open bars, in the order they were opened


def configure(enabled: bool, lines: bool = False) -> None:
    """``enabled``: draw bars (a terminal); ``lines``: where bars are off, say a plain progress line now and
    then instead (a log)."""
    global _enabled, _lines
    _enabled = bool(enabled)
    _lines = bool(lines)


def enabled() -> bool:
    return _enabled


class _Bar:
    def __init__(self, total, desc, unit, waiting=" (working on the next)", eta=True):
        global _open
        from tqdm import tqdm

        try:
            sized = os.get_terminal_size(sys.stderr.fileno()).columns > 0
        except (OSError, ValueError, AttributeError):
            sized = False
        # A terminal that reports no size (a bare pty) gets 80x24: tqdm would draw nothing.
        width = {"dynamic_ncols": True} if sized else {"ncols": 80, "nrows": 24}
        if not eta:  # the caller says the time left in its postfix (tqdm's is the mean pace of its steps)
            width["bar_format"] = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"
        self._tqdm = tqdm(total=total, desc=desc, unit=unit, disable=not _enabled or _open > 0, file=sys.stderr,
                          leave=False, **width)
        self._desc, self._unit, self._total, self._waiting = desc, unit, total, waiting
        self._lines = _lines and not _enabled and _open == 0
        self._t0 = self._last = _clock()
        self._done = 0
        _open += 1
        _bars.append(self)
        self._closed = False
        self._lock = threading.Lock()  # the heartbeat's line and update's
        self._stop = threading.Event()
        self._heart = None
        if self._lines:
            self._heart = threading.Thread(target=self._heartbeat, name=f"rcq progress: {desc}", daemon=True)
            self._heart.start()

    def update(self, n: int = 1) -> None:
        from rcq.errors import interrupt_kept

        interrupt_kept.check()  # a Ctrl-C swallowed in a finalizer since the last step
        self._tqdm.update(n)
        with self._lock:
            self._done += n  # a disabled tqdm does not count
            if self._lines and _clock() - self._last >= LINE_EVERY:
                self._say()

    def _say(self, note: str = "") -> None:
        self._last = _clock()
        done = self._done
        of = "" if self._total is None else f"/{self._total}"
        plural = "" if self._unit == "%" or (done == 1 and not of) else "s"  # (compare's bar: per cent)
        print(f"rcq: {self._desc}: {done}{of} {self._unit}{plural}, "
              f"{self._last - self._t0:.0f} s{note}", file=sys.stderr, flush=True)

    def _beat(self) -> None:
        """The heartbeat: a line where none was said for LINE_EVERY seconds (a step still running)."""
        with self._lock:
            if self._lines and not self._closed and _clock() - self._last >= LINE_EVERY:
                self._say(self._waiting)

    def _heartbeat(self) -> None:
        # wakes every quarter of LINE_EVERY (real seconds); _beat decides by the clock
        while not self._stop.wait(LINE_EVERY / 4):
            self._beat()

    def set_postfix_str(self, text: str) -> None:
        self._tqdm.set_postfix_str(text, refresh=False)

    @property
    def n(self) -> int:
        return self._tqdm.n

    def close(self) -> None:
        global _open
        if not self._closed:
            with self._lock:
                self._closed = True
            self._stop.set()
            if self._heart is not None and self._heart is not threading.current_thread():
                self._heart.join()
            _open -= 1
            if self in _bars:
                _bars.remove(self)
            self._tqdm.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


@contextlib.contextmanager
def closing():
    """Close, on the way out (an error, Ctrl-C), every bar opened inside and left open (review26: a compare
    that stopped left its bar counted as open, and every later bar of the Python session stayed silent)."""
    before = len(_bars)
    try:
        yield
    finally:
        for b in list(_bars[before:]):
            b.close()


def bar(total: int | None, desc: str, unit: str = "render", waiting: str = " (working on the next)",
        eta: bool = True) -> _Bar:
    """A tqdm bar (silent when bars are off or another is open); a context manager with ``update()``.
    ``waiting``: what the heartbeat line adds (a step still running); ``eta=False``: no tqdm's time left (its
    steps' mean pace) nor rate, where the caller's postfix says the time left by each step's cost (a sweep,
    review174)."""
    return _Bar(total, desc, unit, waiting, eta)


@contextlib.contextmanager
def counting(desc: str, total: int | None = None):
    """A bar that steps once per :func:`rcq.io.scene.render` inside the ``with`` block."""
    from rcq.io import scene

    with bar(total, desc) as b:
        hook = b.update
        scene.RENDER_HOOKS.append(hook)
        try:
            yield b
        finally:
            scene.RENDER_HOOKS.remove(hook)


def say(line: str) -> None:
    """Print a line on stdout without breaking a bar on stderr; flushed, so that a log (``rcq sweep ... >
    sweep.log`` from a terminal, whose stderr draws the bar) has each line as it is said (review26: tqdm's
    write does not flush, and a file's stdout is block-buffered: the log stayed empty until 8 KB or the end)."""
    if _enabled:
        from tqdm import tqdm

        tqdm.write(line, file=sys.stdout)
        sys.stdout.flush()
    else:
        print(line, flush=True)

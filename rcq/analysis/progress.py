"""Progress bars for long work (tqdm), on stderr, only where a person watches.

Bars are off unless :func:`configure` turns them on: the CLI does so when
stderr is a terminal and ``--quiet`` is not given, so a pipe, a log file or a
test sees no bar. Lines (``progress`` callables elsewhere) go through
:func:`say`, which keeps them from tearing a bar that is being drawn.
"""

from __future__ import annotations

import sys

_enabled = False


def configure(enabled: bool) -> None:
    global _enabled
    _enabled = bool(enabled)


def enabled() -> bool:
    return _enabled


def bar(total: int | None, desc: str, unit: str = "render"):
    """A tqdm bar (a do-nothing one when bars are off); use as a context manager and ``.update()``."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not _enabled, file=sys.stderr, leave=False,
                dynamic_ncols=True)


def say(line: str) -> None:
    """Print a line on stdout without breaking a bar on stderr."""
    if _enabled:
        from tqdm import tqdm

        tqdm.write(line, file=sys.stdout)
    else:
        print(line, flush=True)

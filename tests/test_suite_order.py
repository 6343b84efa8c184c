"""The suite's own ordering (tests/conftest.py): what it names exists."""

from __future__ import annotations

import re
from pathlib import Path

from tests.conftest import LONG_TESTS

ROOT = Path(__file__).resolve().parent.parent


def test_every_long_test_conftest_starts_first_exists():
    """conftest's ``LONG_TESTS`` moves the long tests to the front of the run by node-id prefix (review40), so
    that pytest-xdist does not leave a one-minute test for the end of one worker. A renamed or moved test
    matches nothing and drops back to its place in the order without a word (the run grows by up to its
    length): each entry must name an existing file and, where it names one, a test function defined in it."""
    for entry in LONG_TESTS:
        path, _, name = entry.partition("::")
        source = ROOT / path
        assert source.is_file(), f"LONG_TESTS names {path}, which does not exist"
        func = name.split("[", 1)[0]
        if func:
            assert re.search(rf"^def {re.escape(func)}\(", source.read_text(encoding="utf-8"), re.M), (
                f"LONG_TESTS names {entry}, but {path} defines no {func}()")

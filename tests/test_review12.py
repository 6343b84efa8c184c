r"""A user's review of the documentation as the specification: every command and snippet of the README, every
``--help`` and the options table tried as written, each number, name, default and range checked against what
the software does. Each test's docstring says what the user did, what happened before and what happens now."""

from __future__ import annotations

import os
import re

import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.options import BY_NAME, RaycastOptions, markdown_table

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")


def test_the_termination_range_printed_is_the_one_enforced(capsys):
    """The README's option table (and the plugin's ``.. pluginparameters::``) gave ``termination`` as
    "0 to 1", and a value out of range was refused with "'termination' must lie in [0, 1] (got 1.5)"; a user
    who then gave 1, the end both name, was refused again, by another rule ("must be below 1"). Now the
    range is declared half-open: the table says "0 to below 1", every refusal says "[0, 1)" (1 with the
    reason), and the values at the ends of each other option's printed range are taken."""
    assert "| `termination` | float | 0 to below 1 |" in markdown_table()
    for bad in (1.0, 1.5, -0.1):
        with pytest.raises(OptionError, match=re.escape("'termination' must lie in [0, 1) (got")):
            RaycastOptions(termination=bad)
    assert RaycastOptions(termination=0.999).termination == pytest.approx(0.999)
    rc = cli.main(["render", "demo", "-D", "res=8", "--raycast", "termination=1", "-o", "/nonexistent/x.exr"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rcq: error: raycast: 'termination' must lie in [0, 1) (got 1.0)"), err
    # every other numeric option takes both ends of the range the table prints (a TF or a mode where needed)
    window = {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.4}
    needs = {"tf_alpha": window, "preintegration_table": {**window, "order": "preintegrated"},
             "storage_bits": {**window, "order": "pre"}}
    for o in BY_NAME.values():
        if o.lo is None or o.hi_open:
            continue
        for end in (o.lo, o.hi):
            value = int(end) if o.type == "integer" else end
            assert getattr(RaycastOptions(**needs.get(o.name, {}), **{o.name: value}), o.name) == value

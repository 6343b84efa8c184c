"""review189 (the lead's, session 22): a command's warnings said once.

The user check: ``rcq study two.xml -o st --quick --res 32`` of a hand-written scene whose media have
``<float name="scale" value="2"/>`` under a TF said "rcq: warning: the medium's scale (2) of the volume has no
effect with a transfer function ..." 4 times, one line a render that checks the options: each
``warnings.catch_warnings()`` that quiets a render's checks inside the study resets Python's "once per place"
registries. The CLI now says each warning's text once per command (since review195 through
``rcq.errors.warnings_once``, which study, sweep, compare, fit and precision also take per call)."""

from __future__ import annotations

import pytest

from rcq import cli
from tests.test_review180 import _user_scene, small  # noqa: F401 (small: a fixture)


# slow tier (session 35): the default run keeps a study's repeated scale warning said once (the same study, from
# Python) in tests/test_review195.py::test_a_python_study_says_a_repeated_warning_once, and the command's warning
# line said once in tests/test_review302.py::test_a_termination_the_scene_or_the_command_gives_is_kept_and_warned
@pytest.mark.slow
def test_a_studys_repeated_warning_is_said_once(tmp_path, capsys, small):  # noqa: F811
    """``rcq study blob.xml -o out --quick --res 16`` of a scene whose medium has scale 2 under a linear TF:
    before, the scale line came 3 times with review180's cut-down settings (4 with the full quick study); now
    once, and it is still said (the check could pass by saying nothing)."""
    path = _user_scene(str(tmp_path))
    text = open(path, encoding="utf-8").read()
    text = text.replace('<medium type="heterogeneous" name="interior">',
                        '<medium type="heterogeneous" name="interior"><float name="scale" value="2"/>')
    assert 'value="2"' in text
    open(path, "w", encoding="utf-8").write(text)
    assert cli.main(["study", path, "-o", str(tmp_path / "out"), "--quick", "--res", "16"]) == 0
    err = capsys.readouterr().err
    said = [line for line in err.splitlines() if line.startswith("rcq: warning:") and "scale (2)" in line]
    assert len(said) == 1, err


def test_different_warnings_are_each_said():
    """Two warnings of different text are both said, the same text again is not (the helper alone, under the
    command's line format)."""
    import io
    import sys
    import warnings

    from rcq.errors import warnings_once

    out, old = io.StringIO(), sys.stderr
    sys.stderr = out
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = lambda message, *_, **__: cli._warn(str(message))
            with warnings_once():
                for m in ("a", "b", "a", "b", "c"):
                    warnings.warn(m, UserWarning, stacklevel=1)
    finally:
        sys.stderr = old
    assert out.getvalue().splitlines() == ["rcq: warning: a", "rcq: warning: b", "rcq: warning: c"]

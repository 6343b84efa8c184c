"""The lead's user check of session 21 (review170): a hand-written scene compared against volpath.

A user wrote a heterogeneous medium (a ``.vol`` of their own, its grid turned and scaled by ``to_world``) in a
sphere, with a camera and no ``<emitter>`` (Mitsuba's own examples of media often add the light later), and ran
``rcq compare scene.xml --quick -o cmp``. Before: every row had RMSE 0 (both renderers drew 0 in every pixel:
no light reaches the camera) and compare said ``PASS: raycast and volpath agree``. Now it is refused before
rendering, saying why and which emitter to add.
"""

import pytest

from rcq.analysis.compare import run_compare
from rcq.errors import OptionError
from tests.test_review121 import _user_scene


def _without_emitters(path: str) -> str:
    text = open(path, encoding="utf-8").read()
    start, end = text.index("<emitter"), text.index("<medium")
    open(path, "w", encoding="utf-8").write(text[:start] + text[end:])
    return path


def test_a_scene_without_an_emitter_is_refused_rather_than_passed_on_zeros(tmp_path):
    scene = _without_emitters(_user_scene(tmp_path, '<integrator type="volpath"/>', albedo=0.0))
    assert "<emitter" not in open(scene, encoding="utf-8").read()
    with pytest.raises(OptionError, match=r"no emitter.*PASS on\s+nothing.*<emitter type=\"constant\"/>"):
        run_compare(scene, str(tmp_path / "a"), res=16, quick=True, progress=lambda line: None)


# slow tier (session 34): the default run keeps the control (an absorbing medium under a constant sky is not
# refused by the emitter check: it renders and passes) in
# tests/test_compare.py::test_compare_passes_and_catches_a_wrong_raycaster (absorb.xml), and this scene with its
# emitters in tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters
@pytest.mark.slow
def test_the_same_scene_with_its_sky_is_compared(tmp_path):
    """The control: the scene as written with its constant sky and sun is not refused by the new check (it
    renders and passes, as review121's tests found)."""
    scene = _user_scene(tmp_path, '<integrator type="volpath"/>', albedo=0.0)
    result = run_compare(scene, str(tmp_path / "b"), res=16, quick=True, progress=lambda line: None)
    assert result["agreement"]["passed"]

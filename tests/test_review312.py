"""review312: a back-to-front scene's study judged over its box's outline.

A user studied scenes/demo.xml with ``compositing="back_to_front"`` (``rcq study``, quick, 24 px). The samples and
interpolation sections judge each setting over the pixels where the reference sees the medium (its opacity AOV
1 - T above 0, ``Study._medium_seen``), but back to front keeps no opacity: the AOV was refused, and the scene was
judged over the cube's silhouette, 541 of 576 pixels, where the same scene front to back is judged over the 154
the medium shows in (review309). Its bits section said "the scene's termination=0.001 off", though back to front
never terminates early. Now the opacity is rendered front to back at termination 0 (the same image in float), so
both orders are judged over the same 154 pixels, and the bits text names no termination of a back-to-front scene.
"""

import os

import numpy as np
import pytest

from rcq.analysis import study as st
from rcq.io import images as io
from rcq.scenes import path as scene_path


def _demo(folder, compositing):
    """scenes/demo.xml with ``compositing`` set (the file leaves it to the default, front to back), its grid's
    path made absolute."""
    with open(scene_path("demo.xml")) as f:
        xml = f.read()
    xml = xml.replace('<float name="samples_per_voxel" value="$f"/>',
                      f'<float name="samples_per_voxel" value="$f"/>\n<string name="compositing" '
                      f'value="{compositing}"/>')
    xml = xml.replace('value="data/demo.vol"', f'value="{scene_path("data/demo.vol")}"')
    assert xml.count(compositing) == 1 and scene_path("data/demo.vol") in xml
    path = os.path.join(folder, f"demo_{compositing}.xml")
    with open(path, "w") as f:
        f.write(xml)
    return path


def _study(folder, compositing):
    return st.Study(str(folder), True, progress=lambda *a, **k: None, scene=_demo(str(folder), compositing), res=24)


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    return {c: _study(tmp_path_factory.mktemp(c), c) for c in ("front_to_back", "back_to_front")}


def test_back_to_front_scene_is_judged_where_the_medium_is_seen(studies):
    """Before: back to front 541 of 576 pixels ("by" the silhouette), front to back 154 (by the opacity)."""
    b2f, f2b = studies["back_to_front"], studies["front_to_back"]
    assert b2f.user_scene()[1].compositing == "back_to_front" and f2b.user_scene()[1].compositing == "front_to_back"
    (m_b, by_b), (m_f, by_f) = b2f._judged(), f2b._judged()
    assert by_b == by_f == "opacity"
    assert m_f.size == 576 and 0 < m_f.sum() < m_f.size  # (the demo's medium covers part of the frame, 154 px)
    assert int(m_b.sum()) == int(m_f.sum())
    assert np.array_equal(m_b, m_f)


def test_both_orders_render_the_same_float_image(studies):
    """The reasoning of the mend: in float, front to back at termination 0 and back to front composite the same
    samples, C = sum_i c_i a_i prod_{j<i} (1 - a_j), one summed from the front, the other folded from the back:
    equal but for float32 rounding. Each of the n samples along a ray rounds once or twice per channel (relative
    2^-24 each), so the two differ by at most about 4 n 2^-24 of the largest partial sum; n is below 64 samples per
    voxel times the 3 x 64 voxels across the grid's diagonal, about 12300: 3e-3 of the largest value. The images
    here agree far closer (measured at 24 px: 6.0e-8 at most, 7.5e-8 of the largest value 0.79, a unit in the last
    place), and the background pixels exactly."""
    b2f = studies["back_to_front"]
    ref = b2f._reference()  # (back to front, post, f = 64)
    f2b = io.colour(st.render(b2f.user_scene()[0], integrator=b2f._raycast(
        **st.REFERENCE, compositing="front_to_back", termination=0.0), seed=0)).astype(np.float64)
    assert ref.shape == f2b.shape and ref.max() > 0
    scale = float(np.abs(ref).max())
    assert float(np.abs(ref - f2b).max()) <= 3e-3 * scale
    seen = b2f._medium_seen()
    assert np.array_equal(ref[~seen], f2b[~seen])  # (no sample of the medium: the background alone, both orders)


def test_bits_text_names_no_termination_of_a_back_to_front_scene(studies, monkeypatch):
    """Before: "Front to back is rendered without early termination (the scene's termination=0.001 off)" of a
    back-to-front scene, its numbers' termination.scene 0.001."""
    from rcq.analysis import plots

    # (session 35: the section's charts not drawn, matplotlib 2.4 of the bits section's 3.8 s here, measured; what is
    # checked is its numbers and text)
    for name in ("error_vs_bits_plot", "image_strip", "rate_error_plot"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)
    from rcq.analysis import sweep

    monkeypatch.setitem(st.SCENE_BITS, "quick", [8])  # (one fixed-point buffer: the text is the question)
    # (session 35: each setting timed by one warm render, not sweep.more_warm's 3 or more: the errors, masks and
    # text are checked here, not the times)
    monkeypatch.setattr(sweep, "WARM_MIN", 1)
    monkeypatch.setattr(sweep, "WARM_SECONDS", 0.0)
    for comp, said in (("back_to_front", False), ("front_to_back", True)):
        s = studies[comp]
        s.bits()
        sec = s.results["sections"]["bits"]
        text = sec["text"]
        assert ("the scene's termination=" in text) is said, text
        assert "rendered without early termination" in text  # (front to back's renders, in both studies)
        assert sec["numbers"]["termination"] == {"front_to_back": 0.0, "scene": 0.001 if said else None}

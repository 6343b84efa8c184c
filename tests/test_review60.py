"""Review 60: ``rcq compare`` (raycast against Mitsuba's ``volpath``) on scenes written the way other people
write them: films with Mitsuba's default gaussian filter, sensor media, shapes other than the grid's cube."""

import sys

sys.path.insert(0, __file__.rsplit("/", 1)[0])


def test_compare_under_a_gaussian_film_tests_the_pixels_a_box_filter_leaves(tmp_path):
    """A user's scene as review 44's (a fog cube, the sensor names its medium, the camera outside the cube at
    z = 6, no ``<rfilter>``: Mitsuba's default gaussian, radius 2); ``rcq compare s.xml --res 24 --quick``.
    volpath renders the samples whose rays miss the cube 0, and the gaussian splats each into the pixels
    within two pixels of it, all of which compare leaves out. Before: 16 of the 576 pixels kept for the
    agreement (4 at z = 7, 100 at z = 4, 256 at z = 3). Now the agreement renders a copy of the film with
    ``<rfilter type="box"/>`` (said in a line and in compare.json's ``agreement_rfilter``), a sample reaches
    its own pixel only: 64 pixels kept (36, 144, 400), and the two renderers still agree."""
    from test_review44 import _xml

    from rcq.analysis.compare import run_compare

    said = []
    r = run_compare(_xml(tmp_path, "0,0,6", True), str(tmp_path / "out"), res=24, quick=True,
                    progress=said.append)
    assert r["agreement"]["pixels"] == 64 and r["agreement"]["passed"], r["agreement"]
    assert r["volpath_escapes"]["pixels"] == 576 - 64
    assert r["agreement_rfilter"] == {"scene": "GaussianFilter", "agreement": "BoxFilter"}
    line = next(s for s in said if "box reconstruction filter" in s)
    assert "gaussian (radius 2 pixels)" in line and "speed rows render the scene's own filter" in line, line


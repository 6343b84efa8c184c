"""review77: a new user follows the README; what it promised and the code did otherwise."""

import math
import re

import numpy as np
import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.optics.transfer import LinearTF, from_json
from tests.conftest import scene_path


@pytest.mark.parametrize("points,named", [
    # a tie (README's Limits: "unsorted or duplicate control points ... rejected, naming ... the row")
    ("0 0 0 0 0; 0.5 1 1 1 1; 0.5 1 1 1 1", r"control point 3 \(value 0\.5\) is not above control point 2 "
                                          r"\(value 0\.5\)"),
    # a decrease inside a longer TF: the first pair out of order is named, not only the list of values
    ("0 0 0 0 0; 0.7 1 1 1 1; 0.4 1 1 1 1; 1 1 1 1 1", r"control point 3 \(value 0\.4\) is not above control "
                                                      r"point 2 \(value 0\.7\)"),
    # the very first row at fault
    ("nan 0 0 0 0; 1 1 1 1 1", r"control point 1: its value must be finite \(got nan\)"),
    ("0 0 0 0 0; 0.5 1 1 1 1; inf 1 1 1 1", r"control point 3: its value must be finite \(got inf\)"),
])
def test_a_tf_whose_values_are_out_of_order_or_not_finite_names_the_row(points, named, tmp_path, capsys):
    """A user types ``rcq render demo --raycast "tf_points=0 0 0 0 0; 0.7 1 1 1 1; 0.4 1 1 1 1; 1 1 1 1 1"``
    (the README's Limits table: a TF with NaN, unsorted or duplicate control points is "rejected, naming ...
    the row"). Before, the message named no row: "control-point values must be strictly increasing (got
    [0.0, 0.7, 0.4, 1.0])", and for a NaN value only "control-point values must be finite" (which of a
    64-point TF's rows?), while an opacity of 1.5 was already "control point 2 (value 1): alpha must lie in
    [0, 1]". Now the first point at fault is named with its value: "control point 3 (value 0.4) is not above
    control point 2 (value 0.7)", "control point 1: its value must be finite (got nan)". Exit status 2, one
    line, nothing written."""
    out = tmp_path / "x.png"
    assert cli.main(["render", "demo", "-D", "res=8", "--raycast", f"tf_points={points}", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcq: error: transfer function: "), err
    assert re.search(named, err[0]), err[0]
    assert not out.exists()


def test_the_same_rows_named_from_python_and_from_a_json_tf():
    """The same checks from ``LinearTF`` (Python, a TF file) and a colour/opacity-curve JSON (``color_opacity``,
    as VTK and Slicer store TFs): the row is named there too. Before: "the values of 'opacity' must be
    strictly increasing (got [-1000.0, 0.0, -5.0])" and "'color' must be finite". A TF whose values increase
    still loads (the check refuses only what it names)."""
    with pytest.raises(OptionError, match=r"control point 2 \(value 1\) is not above control point 1 \(value 1\)"):
        LinearTF([[1, 0, 0, 0, 0], [1, 1, 1, 1, 1]])
    with pytest.raises(OptionError, match=r"'opacity' must be strictly increasing \(row 3, value -5, is not "
                                          r"above row 2, value 0"):
        from_json({"type": "color_opacity", "color": [[-1000, 0, 0, 0], [700, 1, 1, 1]],
                   "opacity": [[-1000, 0], [0, 0.1], [-5, 0.8]]})
    with pytest.raises(OptionError, match=r"'color' must be finite \(row 2: \[700\.0, 1\.0, nan, 1\.0\]\)"):
        from_json({"type": "color_opacity", "color": [[-1000, 0, 0, 0], [700, 1, math.nan, 1]],
                   "opacity": [[-1000, 0], [0, 0.1]]})
    assert LinearTF([[0, 0, 0, 0, 0], [0.5, 1, 1, 1, 1], [1, 1, 1, 1, 1]]).points.shape == (3, 5)


def _rgba_demo(tmp_path, *, environment: bool) -> str:
    """The bundled demo with an ``rgba`` film (its data by absolute path), with or without its constant sky."""
    folder = scene_path("demo.xml").rsplit("/", 1)[0]
    text = open(scene_path("demo.xml"), encoding="utf-8").read()
    text = text.replace('"data/demo.vol"', f'"{folder}/data/demo.vol"')
    text = text.replace('<rfilter type="box"/>', '<rfilter type="box"/><string name="pixel_format" value="rgba"/>')
    if not environment:
        text, n = re.subn(r'<emitter type="constant">.*?</emitter>', "", text, flags=re.S)
        assert n == 1
    path = tmp_path / ("env.xml" if environment else "noenv.xml")
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_alpha_refusal_says_what_an_rgba_films_alpha_is(tmp_path, capsys):
    """``rcq render scene.xml --alpha -o x.png`` without ``opacity_aov`` is refused; the message said "a film's
    own alpha (pixel_format rgba) is 1 wherever a ray was traced, not the volume's opacity". The README
    (Limits: "its A is Mitsuba's, by volpath's rule: 1 where the scene has an environment emitter, else each
    sample counts with the volume's opacity 1 - T as probability") is right and the message was not: on the
    demo without its sky, 32x32 at 64 spp, the film's A runs 0 to 1 with a mean within 0.01 of the opacity
    AOV's (0.116 against 0.115 measured; 32 spp here), and only with the sky is it 1 in every pixel. Now the message
    says both cases."""
    import mitsuba as mi

    for environment in (True, False):
        path = _rgba_demo(tmp_path, environment=environment)
        text = open(path, encoding="utf-8").read().replace(
            '<string name="tf" value="linear"/>', '<string name="tf" value="linear"/>'
            '<boolean name="opacity_aov" value="true"/>')
        # (session 36: 32 spp, 64 before, and 4 with the sky, where A is 1 in every sample): a sample's A is 1 with
        # probability its opacity p, so A's mean less the AOV's has a variance of at most p (1 - p) / n, p <= 0.12
        # (the measured 0.116), n = 32^2 x 32 = 32768: a standard deviation of 0.0018; the bound 0.01 is 5.6 of it
        img = np.array(mi.render(mi.load_string(text, res="32", spp="4" if environment else "32")))
        assert img.shape == (32, 32, 5)  # R, G, B, the film's A, the opacity AOV
        a, opacity = img[..., 3], img[..., 4]
        if environment:
            assert np.all(a == 1.0)
        else:
            assert a.min() == 0.0 and a.max() == 1.0 and 0.05 < opacity.mean() < 0.5
            assert abs(a.mean() - opacity.mean()) < 0.01, (a.mean(), opacity.mean())
        capsys.readouterr()
        out = tmp_path / "x.png"
        assert cli.main(["render", path, "--alpha", "-D", "res=8", "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--raycast opacity_aov=true" in err and not out.exists()
        assert "1 wherever a ray was traced" not in err
        assert "environment emitter" in err and "noisy estimate of the opacity" in err

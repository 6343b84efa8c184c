r"""review331 (session 37, s37f): bad input a fuzzer found, each refused naming the parameter and what it takes.

A throwaway fuzz (every raycast option through ``mi.load_dict`` and ``set_options`` with wrong types, range ends,
unicode, NaN and inf; random JSON transfer functions; ``mi.traverse`` assignments; the CLI's ``--raycast``) found:

1. a JSON TF whose ``alpha`` or ``color`` is not a number (``"alpha": "a"``, ``"color": {"r": 1}``, a list for
   ``alpha``) raised NumPy's raw ValueError or TypeError out of ``rcq.optics.transfer``, the file and key not named;
   a JSON ``true`` colour was white (``_numbers``, ``_unit``);
2. ``tf_color=True`` (or ``<boolean name="tf_color" value="true"/>``) rendered white, False black, where every
   number option refuses a bool;
3. a number written as a string was read by Python's float(): ``"1_6"`` as 16, full-width ``"１６"`` as 16, in an
   option (``--raycast samples_per_voxel=1_6``, a load_dict string) and in a ``tf_points`` row; Mitsuba's XML
   ``<float>`` refuses both (also ``rcq sweep --param``);
4. order='preintegrated' with a window of tf_lo = tf_hi, or a grid of one huge value, raised ZeroDivisionError or
   OverflowError out of mi.render (the coarse-table check, ``renderer._charge``);
5. a JSON file in UTF-16 or Latin-1 raised the raw UnicodeDecodeError, unnamed; a UTF-8 BOM was refused, a folder
   "did not exist" (``errors.read_json``);
6. ``--raycast X=1e300`` printed NumPy's "overflow encountered in cast" before its refusal;
7. an emitter's NaN or inf light (a sky, a point light, an envmap texel) rendered NaN pixels silently
   (``renderer.check_emitters_finite``).

Each test was run against the code before the mend (``git archive`` of main's 1ae26d7e into a folder, this file
copied in): the JSON cases raised ValueError/TypeError (not OptionError), the bool colours and the underscore and
full-width numbers were taken.
"""

from __future__ import annotations

import json

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.errors import OptionError
from rcq.optics import transfer
from rcq.options import BY_NAME, coerce
from tests.conftest import grid_scene


@pytest.mark.parametrize("obj, key", [
    ({"type": "window", "lo": 0.2, "hi": 0.6, "alpha": "a"}, "alpha"),
    ({"type": "window", "lo": 0.2, "hi": 0.6, "alpha": [0.5, 0.5]}, "alpha"),
    ({"type": "window", "lo": 0.2, "hi": 0.6, "alpha": {"a": 1}}, "alpha"),
    ({"type": "levoy", "iso": 0.5, "color": {"r": 1}}, "color"),
    ({"type": "levoy", "iso": 0.5, "color": "red"}, "color"),
    ({"type": "levoy", "iso": 0.5, "color": [[0, 1], 0]}, "color"),
    ({"type": "window", "lo": 0.2, "hi": 0.6, "outside_color": [1, "x", 0]}, "outside_color"),
    ({"type": "window", "lo": 0.2, "hi": 0.6, "color": True}, "color"),
    ({"type": "window_level", "window": 1, "level": 0.5, "alpha": [[0.5, None], 1]}, "alpha"),
])
def test_malformed_json_tf_values_are_option_errors_naming_the_key(tmp_path, obj, key):
    """Before: ValueError ("could not convert string to float: 'a'", "inhomogeneous shape") or TypeError ("float()
    argument must be ... not 'dict'", "only length-1 arrays"), or (``true``) a white colour taken."""
    path = tmp_path / "tf.json"
    path.write_text(json.dumps(obj), encoding="utf-8")
    with pytest.raises(OptionError, match=rf"'tf' = .*tf\.json.*'{key}' must be"):
        transfer.load(str(path))


def test_a_json_tf_of_numbers_still_loads(tmp_path):
    """The mend's other side: numbers, one or three, taken as before; a 1-entry alpha list is read as its number
    (before: NumPy 2's TypeError, "only 0-dimensional arrays can be converted to Python scalars")."""
    tf = transfer.from_json({"type": "window", "lo": 0.2, "hi": 0.6, "alpha": [0.5], "color": [1, 0.5, 0],
                             "outside_color": 0})
    assert tf.alpha == 0.5 and tf.color == (1.0, 0.5, 0.0) and tf.outside_color == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), [1, True, 0]])
def test_a_bool_is_no_colour(value):
    """Before: True was (1, 1, 1), False (0, 0, 0): a <boolean> typed where an <rgb> was meant, taken."""
    for name in ("tf_color", "tf_outside_color"):
        with pytest.raises(OptionError, match=f"'{name}' must be one or three numbers"):
            coerce(BY_NAME[name], value)


@pytest.mark.parametrize("text", ["1_6", "１６", "1_6.0", "٣"])
def test_python_only_number_spellings_are_refused(text):
    """Python's float() reads "1_6" and "１６" as 16 and Arabic-Indic "٣" as 3; Mitsuba's XML <float> reads none.
    Before: samples_per_voxel, env_samples and tf_color took them."""
    for name, what in (("samples_per_voxel", "a number"), ("env_samples", "an integer"),
                       ("tf_color", "one or three numbers")):
        with pytest.raises(OptionError, match=f"'{name}' must be {what}"):
            coerce(BY_NAME[name], text)
    with pytest.raises(OptionError, match="'tf_points' row .* holds a non-number"):
        transfer.parse_points(f"0 0 0 0 0; {text} 1 1 1 1")


def test_decimal_spellings_still_read(rng):
    """The regex's other side: what float() and Mitsuba both read, random values written every way."""
    for x in rng.uniform(0.5, 64, 8):
        for text in (repr(float(x)), f"{x:.3e}", f" {x:g} ", f"+{x:.2f}", f"{x:.2E}".replace("E+0", "E")):
            assert coerce(BY_NAME["samples_per_voxel"], text) == pytest.approx(float(text), rel=0, abs=0)
    assert coerce(BY_NAME["termination"], ".5") == 0.5 and coerce(BY_NAME["env_samples"], "2.") == 2
    assert transfer.parse_points("0 0 0 0 0; 1. .5 1e-1 1E0 +1").tolist() == [[0] * 5, [1, 0.5, 0.1, 1, 1]]


def test_cli_raycast_underscore_number_exits_2(tmp_path, capsys):
    """In process, the CLI: --raycast samples_per_voxel=1_6 rendered at 16 before (exit 0); now exit 2, one line
    naming the option."""
    rc = cli.main(["render", "absorb", "-D", "res=4", "--spp", "1", "-o", str(tmp_path / "x.exr"),
                   "--raycast", "samples_per_voxel=1_6"])
    err = capsys.readouterr().err
    assert rc == 2 and "'samples_per_voxel' must be a number (got '1_6')" in err
    assert not (tmp_path / "x.exr").exists()


def test_load_dict_bool_colour_is_refused_at_load():
    """Through Mitsuba's dict parser (a Python bool arrives as a boolean property): before, a white window."""
    integ = {"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.6, "tf_color": True}
    with pytest.raises(RuntimeError, match="'tf_color' must be one or three numbers"):
        mi.load_dict(grid_scene(np.full((4, 4, 4), 0.5, np.float32), integrator=integ, res=(4, 4)))


@pytest.mark.parametrize("value, tf, red", [
    (0.5, dict(tf="window", tf_lo=0.5, tf_hi=0.5), True),  # a window of zero width (lo <= hi is allowed)
    # a grid of one value: the table spans 1e-300, and the window, outside the data, is k = 0.4 x 256e300 entries
    # wide (the square overflows for widths of 5e-149 to 7e5 there; a window at the data, 1e13 wide or more, is inf
    # entries wide, whose square is no error): transparent in both orders
    (3e29, dict(tf="window", tf_lo=0.2, tf_hi=0.6), False),
])
def test_preintegrated_degenerate_tables_render_as_post(value, tf, red):
    """order='preintegrated' with the automatic table: before, its coarse-table check raised ZeroDivisionError (a
    window of tf_lo = tf_hi: ``max(k, 1e-300) ** 2`` underflowed to 0) or OverflowError (a grid of one value, 3e29:
    k = 1e302 entries, ``k ** 2``) out of mi.render. A grid of one value is the same constant along every ray, so a
    segment's table entry at (v, v) is the TF's own opacity there and the two orders agree (float32 rounding of the
    compositing: 1e-5)."""
    data = np.full((4, 4, 4), value, np.float32)
    imgs = [np.asarray(mi.render(mi.load_dict(grid_scene(data, res=(4, 4), integrator={
        "type": "raycast", **tf, "tf_alpha": 0.3, "tf_color": "1 0 0", "order": order})), spp=1))
        for order in ("post", "preintegrated")]
    assert np.all(np.isfinite(imgs[1])) and (imgs[0][..., 0].max() > 0.5) == red
    assert np.abs(imgs[1] - imgs[0]).max() < 1e-5


@pytest.mark.parametrize("raw, said", [
    ('{"type": "window", "lo": 0.2, "hi": 0.6}'.encode("utf-16"),
     r"is not UTF-8 text \(UTF-16: .*byte 0xff at offset 0"),
    (b'{"type": "window", "lo": 0.2, "hi": 0.6, "note": "caf\xe9"}', "is not UTF-8 text: byte 0xe9 at offset 53"),
])
def test_a_tf_file_not_in_utf8_is_named(tmp_path, raw, said):
    """A JSON TF saved by Notepad as "Unicode" (UTF-16) or in Latin-1: before, Python's raw UnicodeDecodeError
    ("'utf-8' codec can't decode byte 0xff in position 0"), neither the parameter nor the file named."""
    path = tmp_path / "tf.json"
    path.write_bytes(raw)
    with pytest.raises(OptionError, match=rf"transfer-function file 'tf' = '.*tf\.json' {said}"):
        transfer.load(str(path))


def test_a_tf_file_with_a_utf8_bom_reads_and_a_folder_is_said(tmp_path):
    """A UTF-8 byte-order mark (Notepad's "UTF-8 with BOM") is read as the text it marks (before: refused as "not
    valid JSON: Unexpected UTF-8 BOM"); a folder named as the file is said to be one (before: "does not exist")."""
    path = tmp_path / "tf.json"
    path.write_bytes(b'\xef\xbb\xbf{"type": "window", "lo": 0.2, "hi": 0.6}')
    assert (transfer.load(str(path)).lo, transfer.load(str(path)).hi) == (0.2, 0.6)
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(OptionError, match=r"'.*dir\.json' is a folder, not a JSON file"):
        transfer.load(str(tmp_path / "dir.json"))


@pytest.mark.parametrize("option", ["samples_per_voxel", "termination", "env_samples", "max_depth"])
def test_cli_huge_number_is_one_line(tmp_path, capsys, option):
    """--raycast X=1e300: the refusal alone on stderr. Before, "rcq: warning: overflow encountered in cast" (NumPy's,
    from errors.shown's float32 of the value) came first, one line more than test_fuzz_cli allows a refusal."""
    rc = cli.main(["render", "absorb", "-D", "res=4", "--spp", "1", "-o", str(tmp_path / "x.exr"),
                   "--raycast", f"{option}=1e300"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"'{option}' must" in err[0] and "1e+300" in err[0]


def test_window_beyond_float32_says_no_numpy_warning():
    """A window's ends beyond float32's range the wrong way round (lo 1e301 above hi 1e300): both are inf in float32,
    as the kernel compares them, so equal there and taken (WindowTF's rule), now without NumPy's "overflow
    encountered in cast" RuntimeWarning (before: the warning, from that float32 comparison, at every build)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tf = transfer.WindowTF(1e301, 1e300)
    assert tf.opacity_support() == (np.inf, np.inf)


def _lit_scene(emitter: dict, **integ):
    d = grid_scene(np.full((4, 4, 4), 0.5, np.float32), res=(4, 4), albedo=0.5,
                   integrator={"type": "raycast", **integ})
    d["light"] = emitter
    return d


@pytest.mark.parametrize("emitter, key", [
    ({"type": "constant", "radiance": {"type": "rgb", "value": [float("nan"), 1, 1]}}, "radiance.value"),
    ({"type": "constant", "radiance": {"type": "rgb", "value": [1, float("inf"), 1]}}, "radiance.value"),
    ({"type": "point", "position": [0, 0, 4], "intensity": {"type": "rgb", "value": [float("nan")] * 3}},
     "intensity.value"),
    ({"type": "envmap", "bitmap": mi.Bitmap(np.where(np.arange(96).reshape(4, 8, 3) == 5, np.nan, 1.0)
                                            .astype(np.float32))}, "data"),
])
def test_a_nan_or_inf_light_is_refused_naming_it(emitter, key):
    """An emitter's light of NaN or inf (Mitsuba takes it at load): before, the render returned NaN or inf pixels
    silently (measured on 1ae26d7e, of 48 values: 16 for the sky of R = NaN, 48 for the NaN point light, 4 for the
    envmap's one NaN texel; physical mode, albedo 0.5)."""
    scene = mi.load_dict(_lit_scene(emitter))
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, spp=1)
    assert "'light'" in str(info.value.__cause__) and f"'{key}'" in str(info.value.__cause__)


def test_a_nan_sky_through_params_update_is_refused_and_a_finite_one_renders():
    """The same through mi.traverse (an edit of the sky between frames), and the check's other side: a finite
    sky of 2 renders finite, brighter than one of 1."""
    scene = mi.load_dict(_lit_scene({"type": "constant", "radiance": {"type": "rgb", "value": [1, 1, 1]}},
                                    tf="window", tf_lo=0.2, tf_hi=0.4))
    params = mi.traverse(scene)
    one = np.asarray(mi.render(scene, spp=1))
    params["light.radiance.value"] = mi.Color3f(2.0, 2.0, 2.0)
    params.update()
    two = np.asarray(mi.render(scene, spp=1))
    assert np.all(np.isfinite(two)) and np.allclose(two, 2 * one)  # the window misses 0.5: the sky alone, doubled
    params["light.radiance.value"] = mi.Color3f(2.0, float("nan"), 2.0)
    params.update()
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, spp=1)
    assert "'radiance.value' must be finite (got [2.0, nan, 2.0])" in str(info.value.__cause__)


def test_sweep_param_underscore_number_exits_2(tmp_path, capsys):
    """rcq sweep --param samples_per_voxel=1_6: before, rendered at 16 under the name samples_per_voxel-1_6 (exit 0);
    now refused before any render, naming the option (sweep._convert as cli._typed)."""
    rc = cli.main(["sweep", "absorb", "-D", "res=4", "--spp", "1", "-o", str(tmp_path / "sw"),
                   "--param", "samples_per_voxel=1_6"])
    err = capsys.readouterr().err
    assert rc == 2 and "'samples_per_voxel' must be a number (got '1_6')" in err
    assert not (tmp_path / "sw" / "results.json").exists()

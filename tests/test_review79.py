"""review79: follow-ups of reviews 76 and 77 -- a scan's extraction hint, nested media, booleans given as
integers."""

import re

import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.readers import read_scan


@pytest.mark.parametrize("shape", [(4, 5, 6, 1, 3), (4, 5, 6, 2, 3), (4, 5, 6, 2, 1, 3), (4, 5, 6, 2, 3, 2)])
def test_a_scan_with_axes_beyond_the_fourth_is_told_the_slice_that_gives_one_3d_volume(shape, tmp_path):
    """A user renders a NIfTI of shape ``shape`` (a vector field saved without the vector intent; a time series
    of vectors) and follows the message's suggestion to extract one 3D volume with nibabel. Before: the
    (4, 5, 6, 1, 3) file (ITK drops its axis of 1: a 4D scan of 3 volumes) was told ``img.slicer[..., 0]``,
    which gives (4, 5, 6, 1), not a 3D volume; a 6D file (NIfTI holds 7 axes, ITK reads 5) failed with
    SimpleITK's own "RuntimeError: ... Unsupported number of dimensions specified by size: [ 1, 1, 1, 1, 1, 1 ]"
    from rcq's diagnostic. Now every case is a SceneError whose suggested ``img.slicer[...]`` has one index
    per axis beyond the third of the file: applied as written it gives (4, 5, 6), which rcq reads."""
    import nibabel as nib

    path = tmp_path / "v.nii"
    nib.save(nib.Nifti1Image(np.arange(np.prod(shape), dtype=np.float32).reshape(shape), np.eye(4)), str(path))
    with pytest.raises(SceneError) as err:
        read_scan(str(path))
    m = re.search(r"img\.slicer\[\.\.\.((?:, 0)+)\]", str(err.value))
    assert m, str(err.value)
    index = (Ellipsis,) + (0,) * m.group(1).count("0")
    one = nib.load(str(path)).slicer[index]
    assert one.shape == (4, 5, 6), (one.shape, str(err.value))
    nib.save(one, str(tmp_path / "one.nii"))
    scan = read_scan(str(tmp_path / "one.nii"))
    assert scan.data.shape == (6, 5, 4)  # (z, y, x), the file's first voxels: the volume at index 0 of each axis
    assert float(scan.data[0, 0, 1]) == float(np.arange(np.prod(shape)).reshape(shape)[1, 0, 0].ravel()[0])


@pytest.mark.parametrize("prop", ["jitter", "opacity_correction", "empty_space_skipping"])
def test_a_boolean_given_as_an_integer_is_refused_as_mitsuba_refuses_it_saying_to_write_a_boolean(prop):
    """A user writes ``<integer name="jitter" value="1"/>`` in raycast's XML (as ``params['jitter'] = 1``
    works after ``mi.traverse``). Mitsuba's own plugins refuse an integer for a boolean property (Mitsuba
    3.9.1's ``path``: "The property "hide_emitters" has the wrong type (expected boolean, got integer)";
    checked here on ``path`` itself), so raycast keeps the refusal; before, it said only "'jitter' must be
    true or false (got 1)", not that the XML needs a <boolean>. Now the message names the parameter, the
    ``<boolean name="jitter" value="true"/>`` to write and Mitsuba's own rule; ``<boolean>`` renders, and
    ``params['jitter'] = 1`` still switches it on (Python's 1 is True, as a Mitsuba Bool parameter takes it)."""
    import mitsuba as mi

    import rcq.plugins  # noqa: F401  (registers raycast)

    def scene(tag, value, integrator="raycast"):
        return (f'<scene version="3.0.0"><integrator type="{integrator}"><{tag} name="{prop}" value="{value}"/>'
                '</integrator></scene>')

    # the specification: Mitsuba's own path tracer on its boolean; raycast's hide_emitters is read by
    # Mitsuba's SamplingIntegrator before raycast's options, with this very message
    for integrator in ("path", "raycast"):
        with pytest.raises(Exception, match=r"\"hide_emitters\" has the wrong type \(expected boolean, got integer\)"):
            mi.load_string(scene("integer", 1, integrator).replace(f'name="{prop}"', 'name="hide_emitters"'))
    with pytest.raises(Exception) as err:
        mi.load_string(scene("integer", 1))
    msg = str(err.value)
    assert f"'{prop}' must be true or false, a <boolean>: <boolean name=\"{prop}\" value=\"true\"/> in XML" in msg, msg
    assert "got the integer 1" in msg and "expected boolean, got integer" in msg, msg
    with pytest.raises(Exception, match=rf"<boolean name=\"{prop}\" value=\"false\"/>.*got the integer 0"):
        mi.load_string(scene("integer", 0))
    with pytest.raises(Exception, match=rf"<boolean name=\"{prop}\" value=\"true\"/>.*got the number 1\.0"):
        mi.load_dict({"type": "raycast", prop: 1.0})
    on = mi.load_string(scene("boolean", "true")).integrator()
    assert getattr(on.renderer.options, prop) is True
    if prop == "jitter":  # traversed: 1 is taken, as before
        off = mi.load_string(scene("boolean", "false")).integrator()
        params = mi.traverse(off)
        params["jitter"] = 1
        params.update()
        assert off.renderer.options.jitter is True

"""review164: a Mitsuba scripting user of rcq (``mi.load_dict`` scenes with media given by id, several sensors,
films, the ``aov`` integrator, variants switched in one process, ``mi.traverse`` and an optimisation loop as
Mitsuba's tutorials write it), raycast in place of volpath.

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq


def _ball(n: int = 8) -> np.ndarray:
    """An n^3 grid, 1 - r in the unit ball (r from the grid's centre, -1 to 1 across), 0 outside; (Z, Y, X, 1)."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, n)] * 3, indexing="ij")
    return np.clip(1.0 - np.sqrt(x * x + y * y + z * z), 0.0, 1.0).astype(np.float32)[..., None]


def _scene(integrator: dict, by_ref: bool = True, albedo: float = 0.0) -> dict:
    """A Mitsuba user's dictionary: a cube with a null BSDF whose interior is a heterogeneous medium, declared at
    the scene's top level with id 'med' and given by ``{'type': 'ref', 'id': 'med'}`` (``by_ref``), or inside the
    cube (then Mitsuba's key is 'cube.interior_medium...'); a constant environment; one 8x6 box-filtered film."""
    T = mi.ScalarTransform4f
    medium = {"type": "heterogeneous", "albedo": albedo, "scale": 1.0,
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(4.0 * _ball()),
                          "to_world": T().translate([-1, -1, -1]).scale(2)}}
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 6, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 4}},
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
         "cube": {"type": "cube", "bsdf": {"type": "null"}}}
    if by_ref:
        d["med"] = dict(medium, id="med")
        d["cube"]["interior"] = {"type": "ref", "id": "med"}
    else:
        d["cube"]["interior"] = medium
    return d


def _chain(exc) -> list:
    """An exception and every one behind it (Dr.Jit and Mitsuba wrap a plugin's error in their own)."""
    out, seen = [], set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        out.append(exc)
        exc = exc.__cause__ or exc.__context__
    return out


@pytest.mark.parametrize("by_ref", [True, False])
def test_the_negative_data_warning_names_the_key_mi_traverse_gives(by_ref):
    """A user declares the medium once at the scene's top level (``'med': {'type': 'heterogeneous', 'id': 'med',
    ...}``) and gives it to the cube by ``'interior': {'type': 'ref', 'id': 'med'}``, as Mitsuba's documentation
    shows for shared objects; ``mi.traverse(scene)`` names its grid ``'med.sigma_t.data'``. An optimiser's step
    without the tutorial's ``dr.clip`` leaves negative voxels (here the data minus 0.5, min -0.5), and raycast warns,
    telling the user to write ``opt[KEY] = dr.clip(opt[KEY], 0, ...)``. Before, KEY was built from the shape's id,
    ``'cube.interior_medium.sigma_t.data'``: a key neither ``params`` nor the optimiser has (KeyError when copied).
    Now it is ``'med.sigma_t.data'``, the key ``params`` holds; a medium declared inside the cube keeps
    ``'cube.interior_medium.sigma_t.data'``, which is Mitsuba's key there."""
    rcq.set_variant("llvm_ad_rgb")
    scene = mi.load_dict(_scene({"type": "raycast"}, by_ref=by_ref))
    params = mi.traverse(scene)
    want = "med.sigma_t.data" if by_ref else "cube.interior_medium.sigma_t.data"
    assert want in params.keys(), list(params.keys())
    params[want] = mi.TensorXf(4.0 * _ball() - 0.5)
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(scene, spp=1)
    said = [str(w.message) for w in caught if "negative values" in str(w.message)]
    assert len(said) == 1, [str(w.message) for w in caught]
    assert f"said once for {want!r}" in said[0] and f"opt[{want!r}] = dr.clip(opt[{want!r}], 0, ...)" in said[0], \
        said[0]
    if by_ref:
        assert "interior_medium" not in said[0], said[0]


def test_the_changed_between_render_and_backward_warning_names_the_users_keys():
    """A user renders with a gradient on ``'med.sigma_t.data'`` (the medium given by reference, as above), then
    ``params['med.scale'] = 2.0; params.update()`` before ``dr.backward``. raycast warns that the gradient is
    taken at the current values, naming what changed. Before: "'cube.interior_medium.scale' changed between
    mi.render and the backward pass", a key the user's ``params`` does not have. Now: "'med.scale' changed ...".
    The gradient itself is the same either way (the warning's words alone changed)."""
    rcq.set_variant("llvm_ad_rgb")
    scene = mi.load_dict(_scene({"type": "raycast"}))
    params = mi.traverse(scene)
    key = "med.sigma_t.data"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=1, seed=0)
    params["med.scale"] = 2.0
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dr.backward(dr.mean(img, axis=None))
    said = [str(w.message) for w in caught if "changed between mi.render" in str(w.message)]
    assert len(said) == 1, [str(w.message) for w in caught]
    assert said[0].startswith("raycast: 'med.scale' changed between"), said[0]
    assert "med.scale" in params.keys()
    assert np.abs(np.array(dr.grad(params[key]))).sum() > 0.0


@pytest.mark.skipif("llvm_ad_spectral" not in mi.variants(), reason="no llvm_ad_spectral in this build")
def test_a_scattering_environment_in_a_spectral_variant_is_refused_before_the_march():
    """A user switches to ``llvm_ad_spectral`` (``mi.set_variant``) and renders the same scene with albedo 0.5
    under the constant environment. Single scattering is RGB in rcq and refused in spectral variants (README,
    "Limits"). Before: the refusal came from inside the march's symbolic loop, the error ``mi.render`` raised
    being Dr.Jit's "error while performing a custom differentiable operation", behind it "dr.while_loop():
    encountered an exception (see above)", and the OptionError only behind that (three exceptions, the second
    Dr.Jit's loop). Now it is refused where the scene is found to scatter, before the march, as a delta light's was:
    the OptionError ("is spectral: single scattering works in RGB; use an *_rgb or *_mono variant (e.g.
    llvm_ad_rgb)") is the direct cause of ``mi.render``'s error, and no "while_loop" lies in between. The same
    scene with albedo 0 (absorption alone) still renders there."""
    try:
        mi.set_variant("llvm_ad_spectral")
        with pytest.raises(RuntimeError) as e:
            mi.render(mi.load_dict(_scene({"type": "raycast", "samples_per_voxel": 4}, albedo=0.5)), spp=1)
        chain = _chain(e.value)
        assert len(chain) == 2 and isinstance(chain[1], rcq.errors.OptionError), [repr(x)[:120] for x in chain]
        assert "is spectral: single scattering works in RGB" in str(chain[1]) and "llvm_ad_rgb" in str(chain[1])
        assert not any("while_loop" in str(x) for x in chain)
        img = np.array(mi.render(mi.load_dict(_scene({"type": "raycast"}, albedo=0.0)), spp=1))
        assert img.shape == (6, 8, 3) and 0.0 < img.min() < 1.0, (img.shape, img.min())
    finally:
        mi.set_variant("llvm_ad_rgb")


@pytest.mark.skipif("llvm_ad_mono_polarized" not in mi.variants(), reason="no llvm_ad_mono_polarized in this build")
def test_an_environments_single_scattering_renders_in_a_polarized_variant_as_in_its_unpolarized_twin():
    """A user switches to ``llvm_ad_mono_polarized`` (README, "Limits": the polarized variants render the
    intensity as their unpolarized twins do) and renders the scene with albedo 0.5 under the constant
    environment (radiance 1). Before: ``mi.render`` failed, deep in the march, with Color3f's "could not initialize
    element with a value of type 'mitsuba.Spectrum'": the environment's ``eval`` returns a Mueller matrix there,
    which the single-scattering source took as a colour (a delta light's scattering, and the environment seen
    through the volume, rendered). Now the matrix is read by its intensity (its [0, 0] entry,
    ``mi.unpolarized_spectrum``) and the image is ``llvm_ad_mono``'s bit for bit (a box filter: each pixel its
    own samples; mean 0.834 of 8x6 pixels at 4 spp), brighter than absorption alone (albedo 0, mean 0.769: the
    scattered light is there)."""
    images = {}
    try:
        for variant in ("llvm_ad_mono", "llvm_ad_mono_polarized"):
            mi.set_variant(variant)
            for albedo in (0.0, 0.5):
                scene = mi.load_dict(_scene({"type": "raycast", "samples_per_voxel": 4}, albedo=albedo))
                images[variant, albedo] = np.array(mi.render(scene, spp=4, seed=1))
    finally:
        mi.set_variant("llvm_ad_rgb")
    mono, polarized = images["llvm_ad_mono", 0.5], images["llvm_ad_mono_polarized", 0.5]
    assert mono.shape == polarized.shape == (6, 8, 1)
    assert np.array_equal(mono, polarized), np.abs(mono - polarized).max()
    absorbed = images["llvm_ad_mono_polarized", 0.0]
    assert np.array_equal(absorbed, images["llvm_ad_mono", 0.0])
    # the medium's pixels gain the light it scatters (the background's stay 1)
    assert (polarized - absorbed).max() > 0.05 and (polarized >= absorbed - 1e-6).all(), (polarized - absorbed).max()


def test_a_shape_without_an_id_is_named_by_mitsubas_object_key(tmp_path):
    """A user's XML scene gives its cube no id (as most of Mitsuba's examples do); ``mi.traverse`` names the grid
    ``object_<address>.interior_medium.sigma_t.data``. The user renders with a gradient on it, changes the medium's
    ``scale`` before ``dr.backward``, then assigns data with negative voxels. Before, the warnings named
    ``'volume 0.interior_medium.scale'`` and ``'sigma_t.data'`` (``opt['sigma_t.data'] = dr.clip(...)``): neither is a
    key of ``params``. Now they name Mitsuba's keys, the ones ``params`` holds."""
    rcq.set_variant("llvm_ad_rgb")
    vol = tmp_path / "ball.vol"
    mi.VolumeGrid(4.0 * _ball()).write(str(vol))
    scene = mi.load_string(f"""<scene version="3.0.0"><integrator type="raycast"/>
        <sensor type="perspective"><transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/>
        </transform><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="6"/>
        <rfilter type="box"/></film></sensor>
        <emitter type="constant"/>
        <shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="{vol}"/>
                <transform name="to_world"><scale value="2"/><translate value="-1,-1,-1"/></transform></volume>
        </medium></shape></scene>""")
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith(".interior_medium.sigma_t.data"))
    scale = key.replace("sigma_t.data", "scale")
    assert key.startswith("object_") and scale in params.keys(), list(params.keys())
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=1, seed=0)
    params[scale] = 2.0
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dr.backward(dr.mean(img, axis=None))
    said = [str(w.message) for w in caught if "changed between mi.render" in str(w.message)]
    assert len(said) == 1 and said[0].startswith(f"raycast: {scale!r} changed between"), said
    params[key] = mi.TensorXf(4.0 * _ball() - 0.5)
    params.update()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(scene, spp=1)
    said = [str(w.message) for w in caught if "negative values" in str(w.message)]
    assert len(said) == 1 and f"opt[{key!r}] = dr.clip(opt[{key!r}], 0, ...)" in said[0], said


def test_a_change_of_the_sensors_medium_is_said_once_as_the_medium_not_as_a_moved_sensor():
    """A user's camera sits inside the medium (``'medium': {'type': 'ref', 'id': 'med'}`` on the sensor, as
    Mitsuba's documentation has it); ``mi.traverse`` then names the medium through the sensor,
    ``'sensor.medium.scale'``. The user renders with a gradient on the grid, sets ``params['sensor.medium.scale'] =
    2.0`` and calls ``dr.backward``. Before, two warnings: "'sensor' changed (medium.scale) ... render each view with
    its own sensor object, or call dr.backward on each image before moving its sensor" (the camera had not moved)
    and "'sensor.medium.scale' changed ...". Now one, the second. Moving the camera (its ``to_world``) is still said
    as the sensor's change."""
    rcq.set_variant("llvm_ad_rgb")
    T = mi.ScalarTransform4f
    d = _scene({"type": "raycast"})
    d["sensor"]["to_world"] = T().look_at(origin=[0, 0, 0.5], target=[0, 0, -1], up=[0, 1, 0])
    d["sensor"]["medium"] = {"type": "ref", "id": "med"}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    assert "sensor.medium.scale" in params.keys(), list(params.keys())
    key = "sensor.medium.sigma_t.data"

    def said_after(change) -> list:
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=1, seed=0)
        change()
        params.update()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            dr.backward(dr.mean(img, axis=None))
        return [str(w.message) for w in caught if "between mi.render" in str(w.message)]

    said = said_after(lambda: params.__setitem__("sensor.medium.scale", 2.0))
    assert len(said) == 1 and said[0].startswith("raycast: 'sensor.medium.scale' changed between"), said
    moved = T().look_at(origin=[0, 0.1, 0.5], target=[0, 0, -1], up=[0, 1, 0])
    said = said_after(lambda: params.__setitem__("sensor.to_world", mi.AffineTransform4f(moved)))
    assert len(said) == 1 and said[0].startswith("raycast: 'sensor' changed (to_world)"), said

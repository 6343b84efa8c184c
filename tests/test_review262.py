r"""review262: a coloured albedo in physical mode's single scattering.

A user's medium has ``<rgb name="albedo" value="0.9, 0.6, 0.3"/>`` (Mitsuba's own docs write it so) or an albedo
``gridvolume`` of 3 channels that differ. Before: refused, "single scattering takes a grey albedo" (and an ``rgb``
albedo whose first channel was 0, (0, 0.5, 0.5), rendered as a medium that does not scatter: ``Grid.albedo_max``
took its first channel). Now each channel's light scatters by its own albedo. sigma_t is grey, so every
transmittance, and with it the compositing's opacity, is one: only the source J is multiplied by a colour,

.. math::

    J_c(x) = \varpi_c(x)\Big[\sum_l p\,E_{l,c}\,T_l(x) + \sum_k W_{k,c}\,T_k(x)\Big],

and a grey albedo keeps its kernel (its one ``mi.Float``; the same Dr.Jit kernel hash before and after:
benchmarks/review262_kernels.py, BENCHMARKS "## review262"). Reverse mode's shadow adjoint weights are
:math:`-(w_c\cdot\varpi\,p\,E)\,T` with the channels' product, the albedo's own :math:`w_c[c]\,K_c`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import scene_path

T4 = mi.ScalarTransform4f
SUN = (0.3, -1.0, -0.4)


def _np(c):
    return np.array(c, dtype=np.float64).reshape(3, -1).T


def _v(w):
    return mi.Vector3f(*np.asarray(w, np.float32).T)


def _unit(rng, n):
    w = rng.normal(size=(n, 3))
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def _scene(rng, albedo, *, env=False, res=(12, 12), sun=True, data=None, options=None):
    """A 7x8x6 random grid (scale 2) in the cube [-1, 1]^3, its medium's ``albedo`` (a float, an ``rgb`` dict or
    a gridvolume dict placed as sigma_t is), under a sun and/or a constant sky, a camera at (0.9, 1.1, 3.4)."""
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32) if data is None else data
    d = {"type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 2.0, **(options or {})},
         "sensor": {"type": "perspective", "fov": 40,
                    "to_world": T4().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 1}},
         "cube": {"type": "cube", "bsdf": {"type": "null"},
                  "interior": {"type": "heterogeneous", "albedo": albedo, "scale": 2.0,
                               "phase": {"type": "hg", "g": 0.4},
                               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                           "accel": False, "to_world": T4().translate([-1, -1, -1]).scale(2)}}}}
    if sun:
        d["sun"] = {"type": "directional", "direction": list(SUN),
                    "irradiance": {"type": "rgb", "value": [2.0, 1.8, 1.5]}}
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.5, 0.6]}}
    return mi.load_dict(d)


def _albedo_volume(values):
    """A gridvolume albedo of ``values`` (Z, Y, X, 3), placed on the cube as sigma_t is."""
    return {"type": "gridvolume", "data": mi.TensorXf(np.asarray(values, np.float32)), "accel": False,
            "to_world": T4().translate([-1, -1, -1]).scale(2)}


def _coloured_grid(rng, shape=(4, 4, 4)):  # (voxel centres exact in float32)
    a = rng.uniform(0.05, 0.95, shape + (3,)).astype(np.float32)
    a[0, 0, 0] = [0.0, 0.0, 0.0]  # hard values: zero, one, one channel zero
    a[1, 1, 1] = [1.0, 1.0, 1.0]
    a[2, 2, 2] = [0.7, 0.0, 0.4]
    return a


# -- the kernel's source against the float64 twin ---------------------------------------------------------------
RGB_CASES = {"random": None, "zero": (0.0, 0.0, 0.0), "one": (1.0, 1.0, 1.0), "green 0": (0.8, 0.0, 0.35)}


def _points(rng, n, grid):
    x = rng.uniform(-0.95, 0.95, (n, 3))
    # exact points: the box's centre, voxel centres of the extinction grid (a 6x8x7 grid over [-1, 1]^3)
    x[:4] = [[0, 0, 0], [-1 + 2 * 0.5 / 6, -1 + 2 * 0.5 / 8, -1 + 2 * 0.5 / 7], [1 / 6, 0.25, -1 / 7], [0.0, 0.0, 0.9]]
    wi = _unit(rng, n)
    wi[0] = -np.asarray(SUN) / np.linalg.norm(SUN)  # back along the sun, against it
    wi[1] = -wi[0]
    return x, wi


def _apart(rng, gap: float = 0.15):
    """A random rgb albedo in [0.05, 1] whose channels are at least ``gap`` apart: the reversed-channel control
    below needs channels that differ (seed 3553068757 drew red and blue close together, and the reversal moved J by
    0.009, under the control's 0.01, though the kernel matched its twin to 3e-7)."""
    while True:
        a = rng.uniform(0.05, 1.0, 3)
        if min(abs(a[0] - a[1]), abs(a[1] - a[2]), abs(a[0] - a[2])) >= gap:
            return tuple(float(v) for v in a)


# slow tier (session 36): [zero] and [one]; the default run keeps the rgb albedo's source against the float64 twin,
# a channel of 0 exactly 0 and the channels' order in [random] and [green 0]
@pytest.mark.parametrize("case", [c if c in ("random", "green 0") else pytest.param(c, marks=pytest.mark.slow)
                                  for c in sorted(RGB_CASES)])
def test_rgb_albedo_source_matches_the_twin(rng, case):
    """The kernel's source J(x, wi) of an ``rgb`` albedo, a sun, a point light and three given environment
    directions (make_source + with_environment) at 3000 points (exact ones among them: the box's centre, voxel
    centres, wi along and against the sun) against the float64 twin (source_ref of the three channels: its own
    broadcasting, no call of the kernel's conversion): within test_env_scatter's bound (2e-3 max, 1e-4 mean, for
    float32 positions and segment ends). Albedo 0: every channel exactly 0; 1: the grey albedo 1's bits; one
    channel 0: that channel exactly 0. The twin tells the channels' order: the reversed albedo is more than 20 times
    the error and 0.01 away (random and one-channel-0 cases)."""
    from rcq.march import scatter
    from rcq.march.scatter_ref import source_ref
    from rcq.optics.shade import Light
    from rcq.volume.grid import find_grid

    albedo = RGB_CASES[case] or _apart(rng)
    sc = _scene(rng, 0.5, env=True)
    grid = find_grid(sc)
    n = 3000
    x, wi = _points(rng, n, grid)
    dirs = [(_unit(rng, n), rng.uniform(0, 1, (n, 3))) for _ in range(3)]
    lights = [Light("directional", SUN, (0.8, 0.8, 0.7)), Light("point", (2.5, 2.0, 3.0), (6, 5, 4))]
    dt = grid.voxel_length / 8
    given = [(_v(w), mi.Color3f(*np.asarray(c, np.float32).T)) for w, c in dirs]

    def kernel(alb):
        src = scatter.make_source(grid, lights, alb, 0.4, mi.Float(dt))
        src = scatter.with_environment(src, grid, lambda x, wi, sample: given, alb, mi.Float(dt))
        return _np(src(mi.Point3f(*x.T.astype(np.float32)), _v(wi)))

    ours = kernel(albedo)
    ref = source_ref(grid, x, wi, np.array(albedo), 0.4, dt, lights, dirs)
    err = np.abs(ours - ref)
    print(f"{case} {albedo}: max|J - J_ref| {err.max():.2e}, mean {err.mean():.2e}")
    assert err.max() < 2e-3 and err.mean() < 1e-4, (err.max(), err.mean())
    for c in range(3):
        if albedo[c] == 0.0:
            assert np.all(ours[:, c] == 0.0), c
    if case == "one":
        np.testing.assert_array_equal(ours, kernel(1.0))  # (J * Color3f(1, 1, 1) and J * 1: the same bits)
    if len(set(albedo)) == 3:
        swapped = source_ref(grid, x, wi, np.array(albedo[::-1]), 0.4, dt, lights, dirs)
        assert np.abs(swapped - ref).max() > max(0.01, 20 * err.max())


def test_coloured_albedo_grid_source_matches_the_twin(rng):
    """An albedo gridvolume of 3 channels that differ (random in [0.05, 0.95], and voxels of 0, 1 and one channel 0),
    placed on the cube as sigma_t is: the kernel's source (each sample's albedo Mitsuba's sigma_s / sigma_t by
    channel, ColouredAlbedo) against the twin's, whose albedo is its own float64 trilinear lookup of the albedo
    grid by channel (albedo_grid_ref); points at the albedo grid's voxel centres among them, there the voxel's
    exact value (the twin's; the kernel's float32 lookup at the (0.7, 0, 0.4) voxel's centre reads a green under 1e-5
    of its red, the (0, 0, 0) corner voxel exactly 0). Within the same bounds; the channels'
    order shows (swapped 20 times the error away)."""
    from rcq.march import scatter
    from rcq.march.scatter_ref import albedo_grid_ref, source_ref
    from rcq.optics.shade import Light
    from rcq.volume.grid import find_grid

    a = _coloured_grid(rng)
    sc = _scene(rng, _albedo_volume(a), env=True)
    grid = find_grid(sc)
    assert grid.albedo is None and grid.albedo_grid[4] is False
    n = 3000
    x, wi = _points(rng, n, grid)
    Z, Y, X = a.shape[:3]
    for k, (i, j, m) in enumerate(((0, 0, 0), (1, 1, 1), (2, 2, 2))):  # (z, y, x) voxel centres
        x[4 + k] = [-1 + 2 * (m + 0.5) / X, -1 + 2 * (j + 0.5) / Y, -1 + 2 * (i + 0.5) / Z]
    lights = [Light("directional", SUN, (0.8, 0.8, 0.7)), Light("point", (2.5, 2.0, 3.0), (6, 5, 4))]
    dirs = [(_unit(rng, n), rng.uniform(0, 1, (n, 3))) for _ in range(2)]
    given = [(_v(w), mi.Color3f(*np.asarray(c, np.float32).T)) for w, c in dirs]
    dt = grid.voxel_length / 8
    medium = scatter.ColouredAlbedo(grid.medium)
    src = scatter.make_source(grid, lights, grid.albedo_max, 0.4, mi.Float(dt), medium=medium)
    src = scatter.with_environment(src, grid, lambda x, wi, sample: given, grid.albedo_max, mi.Float(dt),
                                   medium=medium)
    ours = _np(src(mi.Point3f(*x.T.astype(np.float32)), _v(wi)))
    to_local = np.linalg.inv(np.array(T4().translate([-1, -1, -1]).scale(2).matrix, np.float64))
    alb = albedo_grid_ref(a, to_local, x)
    np.testing.assert_allclose(alb[4:7], a[[0, 1, 2], [0, 1, 2], [0, 1, 2]], atol=1e-12)  # the twin's own lookup
    ref = source_ref(grid, x, wi, alb, 0.4, dt, lights, dirs)
    err = np.abs(ours - ref)
    print(f"coloured grid: max|J - J_ref| {err.max():.2e}, mean {err.mean():.2e}")
    assert err.max() < 2e-3 and err.mean() < 1e-4, (err.max(), err.mean())
    # (Mitsuba's float32 lookup at a voxel centre weighs the neighbours by up to ~1e-6: measured 1.3e-7 of 0.06)
    assert np.all(ours[4] == 0.0) and 0.0 <= ours[6, 1] < 1e-5 * ours[6, 0]
    swapped = source_ref(grid, x, wi, alb[:, ::-1], 0.4, dt, lights, dirs)
    assert np.abs(swapped - ref).max() > max(0.01, 20 * err.max())


# -- renders ----------------------------------------------------------------------------------------------------
def _render(sc, spp=2):
    return np.array(mi.render(sc, spp=spp, seed=7))


# slow tier (session 35): three of the six cases; the default run keeps the sky once and each compositing once in
# [True-options0] (front to back, a sun and the sky), [False-options1] (back to front), [False-options2] (fixed point)
@pytest.mark.parametrize("env,options", [
    pytest.param(env, o, id=f"{env}-options{i}", marks=() if env == (i == 0) else pytest.mark.slow)
    for env in (False, True) for i, o in enumerate([{}, {"compositing": "back_to_front"}, {"accumulation_bits": 32}])])
def test_an_rgb_albedo_renders_each_channel_as_that_channels_grey_albedo(rng, env, options):
    """``<rgb name="albedo" value="0.9, 0.6, 0.3"/>`` under a sun (and a constant sky): before, refused ("single
    scattering takes a grey albedo"). Now channel c of the image is, bit for bit, channel c of the same scene's
    image with the grey albedo a_c (sigma_t grey: every transmittance and every drawn direction is the grey
    render's; only J is multiplied by the channel's own albedo), and red and blue differ from the grey mean
    0.6's; front to back and back to front, float and fixed point (32 bits: its colour buffer sized by the
    largest channel, Grid.albedo_max). An rgb albedo of first channel 0, (0, 0.5, 0.5): scattered (before:
    albedo_max was its first channel, 0, and the medium rendered as absorbing alone, its image the albedo 0's)."""
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)
    rgb = (0.9, 0.6, 0.3)

    def scene(albedo):
        return _scene(rng, albedo, env=env, data=data, options=options)

    img = _render(scene({"type": "rgb", "value": list(rgb)}))
    for c, a in enumerate(rgb):
        grey = _render(scene(a))
        np.testing.assert_array_equal(img[..., c], grey[..., c])
    absorb = _render(scene(0.0))
    mean = _render(scene(0.6))  # (their mean: the grey it is not)
    assert np.abs(img[..., 0] - mean[..., 0]).max() > 1e-3 and np.abs(img[..., 2] - mean[..., 2]).max() > 1e-3
    first0 = _render(scene({"type": "rgb", "value": [0.0, 0.5, 0.5]}))
    assert np.array_equal(first0[..., 0], absorb[..., 0]) and (first0[..., 1] - absorb[..., 1]).mean() > 1e-3


def test_a_coloured_albedo_grid_renders(rng):
    """An albedo gridvolume whose channels differ (random, with voxels of 0, 1 and one channel 0), under a sun:
    before, refused naming its size and range; now rendered, channel c of the image that of the render with the
    grey grid of its channel c (repeated in the three), to float32 rounding (each sample's albedo is Mitsuba's
    sigma_s / sigma_t of that channel in both: 2e-6 relative); red and blue differ."""
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)
    a = _coloured_grid(rng)
    img = _render(_scene(rng, _albedo_volume(a), data=data))
    for c in range(3):
        grey = _render(_scene(rng, _albedo_volume(np.repeat(a[..., c:c + 1], 3, axis=3)), data=data))
        np.testing.assert_allclose(img[..., c], grey[..., c], rtol=2e-6, atol=1e-8)
    assert np.abs(img[..., 0] - img[..., 2]).max() > 1e-3


# -- rcq compare against volpath --------------------------------------------------------------------------------
def _xml(tmp_path, albedo_xml: str, env: bool, name="s.xml"):
    """The bundled scatter.xml (volpath, max_depth 2) with the user's ``albedo_xml`` and, with ``env``, a constant
    sky beside its sun."""
    text = open(scene_path("scatter.xml"), encoding="utf-8").read()
    text = text.replace("data/absorb.vol", scene_path("data/absorb.vol"))
    text = text.replace('<float name="albedo" value="$albedo"/>', albedo_xml)
    assert albedo_xml in text
    if env:
        text = text.replace('<emitter type="directional">', '<emitter type="constant"><rgb name="radiance" '
                            'value="0.4, 0.5, 0.6"/></emitter>\n    <emitter type="directional">')
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _swap_channels(monkeypatch):
    """The planted fault: the coloured albedo's channels handed to the source in reverse order."""
    from rcq.march import scatter

    monkeypatch.setattr(scatter, "albedo_colour", lambda r, g, b: mi.Color3f(b, g, r))


# slow tier (session 34; the rgb cases since review320): the default run keeps a coloured albedo against volpath
# (max_depth 2, each channel's image mean) and its channel swap told apart in
# tests/test_review262.py::test_two_volumes_of_coloured_albedos_agree_with_volpath; the albedo grid's source against
# its twin in ::test_coloured_albedo_grid_source_matches_the_twin, the rgb albedo under sun and sky each channel's
# grey render bit for bit in ::test_an_rgb_albedo_renders_each_channel_as_that_channels_grey_albedo[env]; mono's single
# scattering against volpath: tests/test_review13.py::test_a_mono_variant_scatters_the_sky_and_composites_back_to_front
@pytest.mark.slow
@pytest.mark.parametrize("kind, env, variant", [("rgb", False, None), ("rgb", True, None), ("grid", False, None),
                                                ("grid", False, "llvm_ad_mono")])
def test_rcq_compare_of_a_coloured_albedo_against_volpath(tmp_path, capsys, monkeypatch, kind, env, variant):
    """``rcq compare`` of scatter.xml with ``<rgb name="albedo" value="0.9, 0.6, 0.3"/>`` under its sun, under the
    sun and a constant sky, and with an albedo gridvolume of channels that differ (0.9, 0.6, 0.3 in one half,
    0.2, 0.5, 0.8 in the other): before, refused (exit 2, "takes a grey albedo"); now raycast agrees with volpath
    (max_depth 2; the statistical check of the existing physical-mode tests: PASS, exit 0). With the channels
    swapped (a planted fault in :func:`rcq.march.scatter.albedo_colour`) it FAILs (exit 1). When this test was
    written the check compared each pixel's mean of the channels, which the swap changes here only because the sun
    is coloured (3.0, 2.8, 2.5); since review266 (rcq.analysis.stats.agreement) it tests each channel, so a swap
    under a white light FAILs too (tests/test_review266.py).
    In ``llvm_ad_mono`` the coloured grid is Mitsuba's one channel there, read as a grey grid's: PASS (a control:
    read by channel, its Color1f's one channel indexed three times, it passes too)."""
    import rcq.cli as cli
    from rcq.io.volfile import write_vol

    if kind == "rgb":
        albedo = '<rgb name="albedo" value="0.9, 0.6, 0.3"/>'
    else:
        a = np.empty((6, 6, 6, 3), np.float32)
        a[:, :, :3] = [0.9, 0.6, 0.3]
        a[:, :, 3:] = [0.2, 0.5, 0.8]
        write_vol(str(tmp_path / "alb.vol"), a)
        albedo = (f'<volume type="gridvolume" name="albedo"><string name="filename" value="{tmp_path / "alb.vol"}"/>'
                  '<boolean name="accel" value="false"/><transform name="to_world"><scale value="2"/>'
                  '<translate value="-1, -1, -1"/></transform></volume>')
    xml = _xml(tmp_path, albedo, env)
    # review320: the PASS at 8^2 too, the planted fault's size (its kernels shared): 27.7 -> 18.5 CPU s for the grid
    # under the sun, 17.9 -> 8.1 in mono (cold kernel cache, load 18-28)
    args = ["compare", str(xml), "-o", str(tmp_path / "out"), "--quick", "--res", "8", "-q"]
    args += ["--variant", variant] if variant else []
    assert cli.main(args) == 0, capsys.readouterr()
    assert "PASS" in capsys.readouterr().out
    if env or variant:
        return
    _swap_channels(monkeypatch)
    # the planted fault at 8^2 (review269: 0.4 of a 16^2 compare's time, per-ray bound): FAIL
    # (the grid, measured: p(pixel) 3.9e-9, p(image mean) 3.4e-9, max|t| 84, at the level 0.01)
    assert cli.main(args[:3] + [str(tmp_path / "wrong")] + args[4:]) == 1
    out = capsys.readouterr().out
    print(out)
    assert "FAIL" in out


# -- gradients --------------------------------------------------------------------------------------------------
def _loss_weights(rng, shape):
    return rng.uniform(0.2, 1.0, shape).astype(np.float32) * np.array([1.0, 0.3, 2.0, 0.0], np.float32)[
        :shape[-1]]


# slow tier (session 36): [rgb value]; the default run keeps a coloured albedo's per-channel gradient (reverse and
# forward) against central differences in [grid data], and sigma_t's under the rgb albedo in [sigma_t with rgb]
@pytest.mark.parametrize("what", [pytest.param("rgb value", marks=pytest.mark.slow), "grid data",
                                  "sigma_t with rgb"])
def test_coloured_albedo_gradients_match_central_differences(rng, what):
    """Reverse and forward mode of a coloured albedo's render under a sun (deterministic at a seed): the gradient
    of the image's channel-weighted sum (weights 1, 0.3, 2 by channel times random ones, so that a swap of the
    channels' adjoints shows) with respect to the ``rgb`` albedo's value, the coloured albedo grid's data, or
    sigma_t's data under the rgb albedo, along a random direction v, against central differences of the same
    renders (h = 1e-3 along v; the albedo's renders are linear in it, sigma_t's to O(h^2)): within 2 %, not 0;
    forward mode along v within 1e-3 of reverse mode's. The albedo value's gradient per channel is channel c's
    own: the derivative along e_c of the weighted image is the weighted channel c of (image at a - image at 0)
    / a_c (J linear in a_c)."""
    data = rng.uniform(0.2, 1.0, (5, 6, 4)).astype(np.float32)
    if what == "grid data":
        albedo = _albedo_volume(rng.uniform(0.2, 0.9, (3, 4, 3, 3)))
        suffix = "albedo.data"
    else:
        albedo = {"type": "rgb", "value": [0.9, 0.6, 0.3]}
        suffix = "albedo.value.value" if what == "rgb value" else "sigma_t.data"
    sc = _scene(rng, albedo, res=(10, 10), data=data)
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith(suffix))
    x0 = np.array(params[key], np.float64).ravel()
    v = rng.normal(size=x0.size)
    v /= np.linalg.norm(v)
    wgt = _loss_weights(rng, np.array(mi.render(sc, spp=1, seed=1)).shape)

    def kind(values):
        return (mi.Color3f(*(float(c) for c in values)) if what == "rgb value"
                else mi.TensorXf(values.astype(np.float32).reshape(params[key].shape)))

    def loss_at(values):
        params[key] = kind(values)
        params.update()
        return float(np.sum(np.array(mi.render(sc, spp=1, seed=1), np.float64) * wgt))

    h = 1e-3
    fd = (loss_at(x0 + h * v) - loss_at(x0 - h * v)) / (2 * h)
    params[key] = kind(x0)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(sc, params, spp=1, seed=1)
    dr.backward(dr.sum(img * mi.TensorXf(wgt)))
    grad = np.array(dr.grad(params[key]), np.float64).ravel()
    rev = float(grad @ v)
    print(f"{what}: reverse {rev:.6g}, central differences {fd:.6g}")
    assert abs(fd) > 1e-4
    assert abs(rev - fd) < 0.02 * abs(fd), (rev, fd)
    # forward mode along v
    params[key] = kind(x0)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], kind(v))
    img = mi.render(sc, params, spp=1, seed=1)
    fwd = float(np.sum(np.array(dr.forward_to(img), np.float64) * wgt))
    assert abs(fwd - rev) < 1e-3 * abs(rev), (fwd, rev)
    if what == "rgb value":
        zero = np.array(mi.render(_scene(rng, 0.0, res=(10, 10), data=data), spp=1, seed=1), np.float64)
        dr.disable_grad(params[key])
        params[key] = kind(x0)
        params.update()
        full = np.array(mi.render(sc, spp=1, seed=1), np.float64)
        own = np.array([np.sum(((full - zero) * wgt)[..., c]) / x0[c] for c in range(3)])
        np.testing.assert_allclose(grad, own, rtol=2e-3)


def test_coloured_albedo_grid_source_gradient_matches_the_twins_central_differences(rng):
    r"""The source's own derivative in a coloured albedo grid's data (reverse: the replay's ``after(w_c)``;
    forward: the attached albedo's tangent) at 500 points, for the loss :math:`\sum_x w_c(x)\cdot J(x)` with
    weights by channel (1, 0.3, 2 times random ones: a channel's adjoint sent to another shows), against central
    differences of the float64 twin (source_ref with albedo_grid_ref of data +- h u; J is linear in the albedo,
    so they are exact to float64 rounding): along the gradient itself (its norm, measured 2.67 and 2.93) and
    along a random v, within 1e-4 of the norm (float32 against float64: measured 1e-8). The grey rule (each
    voxel's channels taking a third of their summed adjoint) is 10 % of the norm or more away."""
    from rcq.march import scatter
    from rcq.march.scatter_ref import albedo_grid_ref, source_ref
    from rcq.optics.shade import Light
    from rcq.volume.grid import find_grid

    a = _coloured_grid(rng)
    sc = _scene(rng, _albedo_volume(a))
    grid = find_grid(sc)
    params = mi.traverse(grid.medium)
    volume = params.properties["albedo.data"][2]
    n = 500
    x, wi = _points(rng, n, grid)
    lights = [Light("directional", SUN, (0.8, 0.8, 0.7)), Light("point", (2.5, 2.0, 3.0), (6, 5, 4))]
    dt = grid.voxel_length / 8
    w_c = rng.uniform(0.2, 1.0, (n, 3)) * [1.0, 0.3, 2.0]
    v = rng.normal(size=a.size)
    v /= np.linalg.norm(v)
    to_local = np.linalg.inv(np.array(T4().translate([-1, -1, -1]).scale(2).matrix, np.float64))

    def twin_loss(data):
        return float(np.sum(w_c * source_ref(grid, x, wi, albedo_grid_ref(data, to_local, x), 0.4, dt, lights)))

    h = 1e-3

    def fd_along(u):
        u = u.reshape(a.shape)
        return (twin_loss(a + h * u) - twin_loss(a - h * u)) / (2 * h)

    X, W = mi.Point3f(*x.T.astype(np.float32)), _v(wi)
    Wc = mi.Color3f(*w_c.T.astype(np.float32))

    def make():
        dr.enable_grad(params["albedo.data"])
        params.update()
        medium = scatter.ColouredAlbedo(grid.medium)
        return scatter.make_source(grid, lights, grid.albedo_max, 0.4, mi.Float(dt), medium=medium, albedo_ad=volume)

    _, after = make().replay(X, W)
    after(Wc)
    g = np.array(dr.grad(params["albedo.data"]), np.float64).ravel()
    gnorm = np.linalg.norm(g)
    dr.disable_grad(params["albedo.data"])
    params.update()
    src = make()
    dr.set_grad(params["albedo.data"], mi.TensorXf(v.reshape(a.shape).astype(np.float32)))
    fwd = float(np.sum(np.array(dr.forward_to(src(X, W)), np.float64).reshape(3, -1).T * w_c))
    dr.disable_grad(params["albedo.data"])
    params.update()
    fd, fd_g = fd_along(v), fd_along(g / gnorm)
    print(f"|g| {gnorm:.7g} (twin along g {fd_g:.7g}); along v: reverse {g @ v:.7g}, forward {fwd:.7g}, "
          f"twin {fd:.7g}")
    assert gnorm > 1e-3 and abs(fd_g - gnorm) < 1e-4 * gnorm, (fd_g, gnorm)
    assert abs(g @ v - fd) < 1e-4 * gnorm and abs(fwd - fd) < 1e-4 * gnorm, (g @ v, fwd, fd)
    # the grey rule (the channels' adjoints summed, each voxel channel taking a third): not this derivative
    mixed = float(np.sum(w_c * source_ref(grid, x, wi, np.ones((n, 3)), 0.4, dt, lights)
                         * albedo_grid_ref((g / gnorm).reshape(a.shape), to_local, x).mean(axis=1, keepdims=True)))
    assert abs(mixed - fd_g) > 0.1 * gnorm, (mixed, fd_g)


# slow tier (session 36): [True]; the default run keeps the grey kernel of an equal-channel rgb albedo and of grey
# grids (and a coloured one's larger kernel) in [False]; the environment adds the same to every kernel
@pytest.mark.parametrize("env", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_a_grey_albedo_keeps_the_grey_kernel(rng, env):
    """The kernel holds only what the scene needs: an ``<rgb>`` albedo of equal channels (0.7, 0.7, 0.7) renders
    with the grey float albedo's kernel (the same Dr.Jit kernel hash: one opaque Float, no colour), a second grey
    value (0.4) too, and two grey 3-channel albedo grids one kernel; a coloured albedo's kernel is another and
    larger (measured +2 operations for the constant, +38 for a 3-channel grid: its three ratios). Before and
    after review262 the grey kernels' hashes are the same (benchmarks/review262_kernels.py run at both
    checkouts; BENCHMARKS.md "review262")."""
    from rcq.analysis.kernels import largest

    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)

    def kernel(albedo):
        sc = _scene(rng, albedo, env=env, data=data)
        return largest(lambda: _render(sc, spp=1))

    grey = kernel(0.7)
    assert kernel({"type": "rgb", "value": [0.7, 0.7, 0.7]})["hash"] == grey["hash"]
    assert kernel(0.4)["hash"] == grey["hash"]
    rgb = kernel({"type": "rgb", "value": [0.9, 0.6, 0.3]})
    assert rgb["hash"] != grey["hash"] and rgb["operation_count"] > grey["operation_count"]
    a = rng.uniform(0.1, 0.9, (4, 4, 4, 1)).astype(np.float32)
    grey_grid = kernel(_albedo_volume(np.repeat(a, 3, axis=3)))  # (Mitsuba's lookup of three channels in both)
    assert kernel(_albedo_volume(np.repeat(a[::-1], 3, axis=3)))["hash"] == grey_grid["hash"]
    coloured = kernel(_albedo_volume(_coloured_grid(rng)))
    assert coloured["hash"] != grey_grid["hash"] and coloured["operation_count"] > grey_grid["operation_count"]


def test_a_new_coloured_albedo_set_through_traverse_is_read(rng, one_thread):
    """An ``<rgb>`` albedo changed through ``params.update()`` from (0.9, 0.6, 0.3) to (0.2, 0.5, 0.8), then to the
    grey (0.4, 0.4, 0.4) and back to a colour: each render is, bit for bit, a fresh scene's with that albedo (the
    renderer's memo of the constant's read values, HOLD_CONSTANT_READS, keyed by its three variables), and the
    colours' images differ."""
    data = rng.uniform(0.0, 1.5, (7, 8, 6)).astype(np.float32)
    sc = _scene(rng, {"type": "rgb", "value": [0.9, 0.6, 0.3]}, data=data)
    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("albedo.value.value"))
    first = _render(sc)
    for value in ((0.2, 0.5, 0.8), (0.4, 0.4, 0.4), (0.7, 0.1, 0.5)):
        params[key] = mi.Color3f(*value)
        params.update()
        img = _render(sc)
        np.testing.assert_array_equal(img, _render(_scene(rng, {"type": "rgb", "value": list(value)}, data=data)))
        assert np.abs(img - first).max() > 1e-3


def test_two_volumes_of_coloured_albedos_agree_with_volpath(monkeypatch):
    """Two volumes (test_volumes_scatter's cube shadowing a sphere along its white sun) whose albedos are coloured,
    the cube's ``<rgb>`` (0.9, 0.4, 0.2) and the sphere's (0.3, 0.6, 0.9): each volume's samples scatter with their
    own colour, the shadow rays through both. Agrees with volpath (max_depth 2; that module's statistical check
    and its planted fault: shadow rays that see their own volume alone FAIL). Under a white light a swap of the
    channels swaps the image's channels, which that module's check (of the channels' sum, measured: the same
    p-values; review266 has since made rcq compare's own check per channel) does not see: each channel's image
    mean is compared here, within 4 standard errors of the batches (t measured within 1.5), and with the channels
    swapped red and blue are 4 or more apart."""
    from rcq.analysis.batches import render_batches
    from tests.march.test_volumes_scatter import TWO, _check, _scene

    volumes = {"left": {**TWO["left"], "albedo": {"type": "rgb", "value": [0.9, 0.4, 0.2]}},
               "right": {**TWO["right"], "albedo": {"type": "rgb", "value": [0.3, 0.6, 0.9]}}}
    rc, vp = _check(True, None, {}, 31, volumes=volumes)

    def t_by_channel(rc):
        m_rc, m_vp = rc.mean(axis=(1, 2)), vp.mean(axis=(1, 2))  # (batches, C)
        se = np.sqrt(m_rc.var(axis=0, ddof=1) / len(m_rc) + m_vp.var(axis=0, ddof=1) / len(m_vp))
        return (m_rc.mean(axis=0) - m_vp.mean(axis=0)) / se

    t = t_by_channel(rc)
    print("t by channel", t)
    assert np.all(np.abs(t) < 4.0), t
    _swap_channels(monkeypatch)
    rs = _scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0}, True, None, volumes)
    swapped = t_by_channel(render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0))
    print("swapped", swapped)
    assert abs(swapped[0]) > 4.0 and abs(swapped[2]) > 4.0, swapped

r"""review167: gradients of one medium held by several shapes (two organs of one grid, each a shape of its own).

Before, ``VolumeRenderer.gradient_options`` refused any gradient in a scene whose one medium two shapes hold
("gradients of a scene with several volumes (or one medium in several shapes) are not supported"), while the
forward render drew it (``rcq.march.extent.media_pieces``: the rays cut into pieces by volpath's rule). Now the
pieces of one medium are marched as one volume's intervals by ``rcq.march.march.march`` (the march a medium in
one shape takes, whose replay is the reverse mode: its memory does not grow with the steps), and single
scattering's shadow rays through the scene's shapes (``rcq.march.scatter.media_shadow_transmittance``) carry the
reverse and forward derivative of the medium's pieces. Several media (each its own grid) stay refused, the
message saying what is supported.

The twin: :func:`_twin_loss` cuts each ray into the pieces inside the two spheres by the analytic float64
ray-sphere intersection (no kernel code), marches each piece with :func:`rcq.march.march_ref.march_ref` from
the piece's start (the spheres lie strictly inside the grid's box, so a piece's start is inside it and
``maxt`` ends it: the kernel's segments, cut from each piece's start, review120) and composites the pieces front to
back (:math:`C = C_0 + T_0 C_1`, :math:`T = T_0 T_1`). Central differences of its loss (float64, step 1e-4 on a
loss linear in the data through trilinear weights, smooth in the TF's values: a TF of two points at 0 and 1 on
data in [0.1, 0.9] has no kink) err by far less than the tolerance 2e-4 of the largest entry (the one-volume
bound of tests/test_gradients.py); measured 1.4e-7 to 7.0e-7.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.scatter as scatter_module
from rcq.errors import OptionError
from rcq.march.march_ref import march_ref
from tests.conftest import columns

T = mi.ScalarTransform4f
ENV = np.array([0.5, 0.7, 1.0])
CENTERS = [(-0.7, 0.0, 0.0), (0.7, 0.1, 0.0)]
RADIUS = 0.5
TF = {"tf": "linear", "tf_points": "0 0.2 0.5 0.9 0.3; 1 0.9 0.4 0.1 0.8"}
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
TOL = 2e-4
DATA = "med.sigma_t.data"


def _data(seed=1):
    return np.random.default_rng(seed).uniform(0.1, 0.9, (4, 5, 6)).astype(np.float32)


def _scene(integrator, data, albedo=0.0, light=False, env=True, two_media=False, res=4):
    """One medium (id 'med', a 4x5x6 grid over the box [-1.5, 1.5] x [-1, 1]^2) held by two spheres of radius
    0.5 inside it; ``two_media``: each sphere its own medium, its own grid over the same box (``data`` then a
    pair, sphere s0's and s1's)."""
    def medium(data=data, **extra):
        return {"type": "heterogeneous", "albedo": albedo, "scale": 2.0, **extra,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
    d = {"type": "scene", "integrator": {"type": "raycast", **integrator},
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}}}
    if not two_media:
        d["med"] = medium(id="med")
    for i, c in enumerate(CENTERS):
        d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": RADIUS, "bsdf": {"type": "null"},
                      "interior": medium(data[i]) if two_media else {"type": "ref", "id": "med"}}
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": ENV.tolist()}}
    if light:
        d["sun"] = SUN
    return mi.load_dict(d)


def _rays(seed=2, n=40):
    """n rays: half from z = 3 towards the plane z = 0 over the spheres (one sphere each at most, some miss
    both), half from x = -3 along the line of their centres (through both: two pieces each, some miss)."""
    rng = np.random.default_rng(seed)
    m = n // 2
    o = np.stack([rng.uniform(-1.3, 1.3, m), rng.uniform(-0.6, 0.6, m), np.full(m, 3.0)], 1)
    tgt = np.stack([rng.uniform(-1.3, 1.3, m), rng.uniform(-0.6, 0.6, m), np.zeros(m)], 1)
    o = np.concatenate([o, np.stack([np.full(n - m, -3.0), rng.uniform(-0.45, 0.45, n - m),
                                     rng.uniform(-0.45, 0.45, n - m)], 1)])
    tgt = np.concatenate([tgt, np.stack([np.full(n - m, 3.0), rng.uniform(-0.45, 0.45, n - m),
                                         rng.uniform(-0.45, 0.45, n - m)], 1)])
    d = tgt - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True), rng.uniform(-1, 1, (n, 3))


def _sphere_interval(o, d, c, r):
    """(hit, t_in, t_out) of the rays o + t d (unit d) with the sphere |x - c| = r, in float64."""
    oc = o - np.asarray(c, dtype=np.float64)
    b = np.sum(oc * d, 1)
    disc = b * b - (np.sum(oc * oc, 1) - r * r)
    s = np.sqrt(np.maximum(disc, 0.0))
    return disc > 0.0, -b - s, -b + s


def _twin_loss(scene, o, d, dL, grid, opts=None):
    """sum dL . L of the float64 twin (see the module docstring), L = C + T L_env. ``grid``: one grid, or a list
    of each sphere's (several media)."""
    opts = opts or scene.integrator().renderer.options
    n = len(o)
    C, Tr = np.zeros((n, 3)), np.ones(n)
    cuts = [_sphere_interval(o, d, c, RADIUS) for c in CENTERS]
    order = np.argsort(np.stack([c[1] for c in cuts], 1), 1)
    for k in range(len(CENTERS)):
        # (review280: each sphere's k-th pieces in one call, each ray its own start and maxt, not one call a ray:
        # the same float64 march a ray, 0.05 of the time; 'pre' classifies the grid once a call)
        for s, (hit, t_in, t_out) in enumerate(cuts):
            i = np.nonzero(hit & (order[:, k] == s))[0]
            if not i.size:
                continue
            t0 = np.maximum(t_in[i], 0.0)
            g = grid[s] if isinstance(grid, list) else grid
            Ci, Ti = march_ref(g, opts, o[i] + t0[:, None] * d[i], d[i], maxt=t_out[i] - t0)
            if Ci is not None:
                C[i] += Tr[i, None] * Ci
            Tr[i] *= Ti
    return float(np.sum(dL * (C + Tr[:, None] * ENV)))


def _central(f, x, h=1e-4):
    x = np.array(x, dtype=np.float64)
    out = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        p, m = x.copy(), x.copy()
        p[idx] += h
        m[idx] -= h
        out[idx] = (f(p) - f(m)) / (2 * h)
    return out


_columns = columns  # review314: moved to tests/conftest.py (test_review245 and 308 import it from here)


def _backward(scene, key, o, d, dL):
    """The replay's gradient of sum dL . L in ``key`` (``VolumeRenderer.backward``, as render_backward runs it)."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    ray = mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d))
    scene.integrator().renderer.backward(scene, ray, None, _columns(mi.Color3f, dL))
    return np.array(dr.grad(params[key]), dtype=np.float64)


# slow tier (session 34): [pre] (5.2 s cold: the twin's central differences of 120 voxels, twice); the default run keeps
# the two spheres' pieces of one grid against the twin in [physical] and [post], pre-classification's data gradient
# against central differences in tests/test_review105.py::test_forward_reverse_and_central_differences_agree[pre-data]
@pytest.mark.parametrize("mode", ["physical", "post", pytest.param("pre", marks=pytest.mark.slow)])
def test_the_data_gradient_of_one_medium_in_two_spheres_matches_the_twin(mode):
    """A user optimises one grid that two spheres hold (two organs of one scan) and asks ``sigma_t.data``'s
    gradient. Before: OptionError "gradients of a scene with several volumes (or one medium in several shapes)
    are not supported". Now the reverse mode's gradient (120 voxels, 40 rays, 20 along the spheres' centres
    through both) is within 2e-4 of the largest central difference of the float64 twin (measured 1.7e-7
    physical, 1.4e-7 post, 1.5e-7 pre), and the gradient is not that of one sphere alone (the rays through the
    second sphere move it by more than 0.1 of its largest entry)."""
    integrator = {} if mode == "physical" else {**TF, "order": mode}
    data = _data()
    o, d, dL = _rays()
    scene = _scene(integrator, data)
    with pytest.warns(UserWarning, match="scale") if mode != "physical" else _nothing():
        g = _backward(scene, DATA, o, d, dL).reshape(data.shape)
    grid = scene.integrator().renderer.grid(scene)
    held = grid.data.copy()

    def loss(x):
        grid.data = x
        try:
            return _twin_loss(scene, o, d, dL, grid)
        finally:
            grid.data = held
    fd = _central(loss, held.astype(np.float64))
    err = np.abs(g - fd).max() / np.abs(fd).max()
    print(f"{mode}: max|fd| {np.abs(fd).max():.4g}, error {err:.3g} of it")
    assert np.abs(fd).max() > 0.05
    assert err <= TOL, err
    # the second sphere's share: the twin with the second sphere's pieces left out differs
    global CENTERS
    both = CENTERS
    try:
        CENTERS = both[:1]
        fd_one = _central(loss, held.astype(np.float64))
    finally:
        CENTERS = both
    assert np.abs(fd_one - fd).max() > 0.1 * np.abs(fd).max()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.filterwarnings("ignore:the medium's scale")
@pytest.mark.parametrize("key", ["integrator.tf_points_color", "integrator.tf_points_alpha"])
def test_the_tf_gradient_of_one_medium_in_two_spheres_matches_the_twin(key):
    """The TF's colours or opacities asked in the scene whose one medium two spheres hold (post-classified,
    the explicit TF adjoint). Before: refused as several volumes. Now within 2e-4 of the largest central
    difference of the twin in the TF's points (measured 1.4e-7 colours, 6.8e-7 opacities)."""
    data = _data()
    o, d, dL = _rays()
    scene = _scene(TF, data)
    g = _backward(scene, key, o, d, dL)
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    pts = opts.tf.points
    x0 = pts[:, 1:4].T if key.endswith("color") else pts[:, 4]  # (3, K) as the Color3f array reads
    kind = key.split(".", 1)[1]
    fd = _central(lambda x: _twin_loss(scene, o, d, dL, grid, opts.with_traversed(
        {kind: x.T if kind == "tf_points_color" else x})), x0)
    err = np.abs(g.reshape(fd.shape) - fd).max() / np.abs(fd).max()
    print(f"{key}: max|fd| {np.abs(fd).max():.4g}, error {err:.3g} of it")
    assert np.abs(fd).max() > 0.01
    assert err <= TOL, err


def _mi_render_derivatives(make, key, seed=3, reverse_only=False):
    """(reverse . t, forward along t, central difference of the kernel along t) of sum w . mi.render(scene):
    reverse by dr.backward through mi.render, forward by dr.forward_to, the difference of two renders at
    x +- 1e-3 t (float32 images: about 1e-4 relative). ``reverse_only``: (reverse . t, None, None), the other
    renders left out (session 35: a planted fault's reverse derivative, compared with the true one's)."""
    rng = np.random.default_rng(seed)
    scene = make()
    params = mi.traverse(scene)
    x0 = np.array(params[key])
    t = rng.uniform(-1, 1, x0.shape).astype(np.float32)

    def typed(v):
        return mi.TensorXf(v) if key.endswith("data") else (mi.Color3f(*v) if v.ndim == 2 else mi.Float(v))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=2, seed=seed)
    w = rng.uniform(-1, 1, np.array(img).shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    rev = float(np.sum(np.array(dr.grad(params[key]), dtype=np.float64) * t))
    if reverse_only:
        return rev, None, None
    scene = make()
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=2, seed=seed)
    dr.set_grad(params[key], typed(t))
    dr.forward_to(img)
    fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))

    def loss(x):
        s = make()
        p = mi.traverse(s)
        p[key] = typed(x.astype(np.float32))
        p.update()
        return float(np.sum(np.array(mi.render(s, p, spp=2, seed=seed), dtype=np.float64) * w))
    h = 1e-3
    fd = (loss(x0 + h * t) - loss(x0 - h * t)) / (2 * h)
    return rev, fwd, fd


@pytest.mark.filterwarnings("ignore:the medium's scale")
# slow tier (session 35): [integrator.tf_points_color] (1.6 s cold); the default run keeps the TF's points through
# mi.render in [integrator.tf_points_alpha], the colours' gradient against the twin in
# ::test_the_tf_gradient_of_one_medium_in_two_spheres_matches_the_twin
@pytest.mark.parametrize("key", [DATA, pytest.param("integrator.tf_points_color", marks=pytest.mark.slow),
                                 "integrator.tf_points_alpha"])
def test_mi_render_reverse_and_forward_agree_in_tf_mode(key):
    """Through mi.render (its kept final state, the one-pass TF adjoint): dr.backward's gradient along a random
    direction equals dr.forward_to's derivative (measured 2e-8 to 5e-7 apart, relative) and a central difference of
    the kernel (1e-3 steps of float32 images: within 2e-3 relative, measured 7.7e-4 data, 5.7e-5 colours, 3.5e-4
    opacities; the twin's bound above is the tight one) on the scene whose one medium two spheres hold.
    Before: both refused."""
    rev, fwd, fd = _mi_render_derivatives(lambda: _scene(TF, _data()), key)
    print(key, rev, fwd, fd)
    assert abs(fd) > 1e-3
    assert abs(rev - fwd) <= 1e-5 * abs(fwd)
    assert abs(rev - fd) <= 2e-3 * abs(fd)


# slow tier (session 35): [med.albedo.value.value] (1.9 s cold); the default run keeps the shadow rays' walk through
# both spheres carrying the derivative in [med.sigma_t.data] (with its planted fault, the walk's adjoint left out)
@pytest.mark.parametrize("key", [DATA, pytest.param("med.albedo.value.value", marks=pytest.mark.slow)])
def test_single_scattering_through_both_spheres_has_its_derivative(key, monkeypatch):
    """Physical mode with a sun: each sample's shadow ray is walked through the scene's shapes (it leaves one
    sphere and may enter the other, ``media_shadow_transmittance``). Before: refused (and that walk had no
    reverse mode: NotImplementedError). Now its pieces in the medium carry the derivative: dr.backward's and
    dr.forward_to's derivative along a random direction agree (measured 1e-7 apart) and match a central
    difference of the kernel (measured 2.9e-4 relative for the data, 1.1e-5 for the albedo; bound 2e-3). The
    shadows' share is checked: with their adjoint left out (the walk given no weight) the data's reverse
    derivative is off by more than 1 %."""
    def make():
        return _scene({}, _data(), albedo=0.6, light=True, env=False, res=8)
    rev, fwd, fd = _mi_render_derivatives(make, key)
    print(key, rev, fwd, fd)
    assert abs(fd) > 1e-3
    assert abs(rev - fwd) <= 1e-5 * abs(fwd)
    assert abs(rev - fd) <= 2e-3 * abs(fd)
    if key == DATA:
        walk = scatter_module.media_shadow_transmittance

        def without_adjoint(exit, x, w, t_max, refiners=None, weight=None, tangent=None):
            return walk(exit, x, w, t_max, refiners, None, tangent)
        # (review260: the adjoint by the walk's weight alone, not by the segments its walk for T keeps)
        monkeypatch.setattr(scatter_module.adjoint, "SHADOW_KEPT", False)
        monkeypatch.setattr(scatter_module, "media_shadow_transmittance", without_adjoint)
        rev_dropped, _, _ = _mi_render_derivatives(make, key, reverse_only=True)
        assert abs(rev_dropped - fd) > 1e-2 * abs(fd), (rev_dropped, fd)


@pytest.mark.filterwarnings("ignore:the medium's scale")
@pytest.mark.parametrize("integrator", [{}, TF])
def test_the_forward_render_of_one_medium_in_two_shapes_is_the_same_image(integrator):
    """A render whose state is kept for a backward pass (``final``, as mi.render keeps it where a gradient
    follows) now marches the medium's pieces by ``march`` (one volume's intervals), a render that keeps nothing
    by ``march_volumes`` as before: the same radiance bit for bit (40 rays, some through both spheres), and the
    kept state holds the pieces the replay marches without walking the scene again."""
    scene = _scene(integrator, _data())
    R = scene.integrator().renderer
    o, d, _ = _rays()
    ray = mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d))
    final = {}
    kept = np.array(R.sample(scene, ray, final=final)[0])
    plain = np.array(R.sample(scene, ray)[0])
    assert plain.std() > 1e-2  # the spheres are seen
    assert np.array_equal(kept, plain)
    assert len(final["intervals"]) >= 2  # (rays cross both spheres: two pieces)
    t0, t1 = final["intervals"][1]
    assert np.sum(np.array(t1) > np.array(t0)) >= 5  # (and their second pieces are marched)


@pytest.mark.parametrize("flush", ["scalar", "packet"])
def test_the_reverse_replay_launches_the_same_kernels_at_four_times_the_steps(monkeypatch, flush):
    """The replay pattern: the reverse mode of one medium in two spheres marches its primal and replays it in
    symbolic loops, so the kernels it launches do not grow with the steps (f = 1 and f = 4: the same count).
    Each flush of the data's adjoint pinned (review305's packet flush in pairs is taken where its estimated samples
    pay for its array, so f = 4 took it here and f = 1 did not: 19 kernels against 18, a path's own count, not
    growth with the steps): the scalar flush (``PHYSICAL_PACKED`` off) and the packet (its break-even 0)."""
    from rcq.march import adjoint as A

    if flush == "scalar":
        monkeypatch.setattr(A, "PHYSICAL_PACKED", False)
    else:
        monkeypatch.setattr(A, "PHYSICAL_PACKED_SAMPLES_PER_FLOAT", 0.0)
    o, d, dL = _rays()

    def kernels(f):
        scene = _scene({"samples_per_voxel": f}, _data())
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            g = _backward(scene, DATA, o, d, dL)
            n = sum(1 for k in dr.kernel_history((dr.KernelType.JIT,)) if k.get("size", 0) > 1)
        assert np.abs(g).max() > 0.0
        return n
    counts = [kernels(1.0), kernels(4.0)]
    assert counts[0] == counts[1], counts


# -- several media, each its own grid ----------------------------------------------------------------------------

def _two_media(integrator, **kw):
    return _scene(integrator, (_data(1), _data(5)), two_media=True, **kw)


# slow tier (session 34): [post] (2.6 s cold); the default run keeps each of two media's gradient against the twin in
# [physical], and the post-classified one through mi.render in
# test_one_of_two_media_through_mi_render_matches_the_kernel[integrator1]
@pytest.mark.parametrize("mode", ["physical", pytest.param("post", marks=pytest.mark.slow)])
def test_each_of_two_media_has_its_data_gradient_matching_the_twin(mode):
    """Two spheres, each its own medium and grid (two organs, two scans), both grids' sigma_t.data asked.
    Before: OptionError "gradients of a scene with several volumes ... are not supported". Now the reverse mode
    (the primal march of both media's pieces onto one state, then its replay) gives each grid its gradient:
    within 2e-4 of the largest central difference of the float64 twin (measured 2.7e-7 and 5.1e-7 physical,
    1.5e-7 and 7.0e-7 post-classified; half the rays cross both spheres, two pieces composited onto one state)."""
    scene = _two_media({} if mode == "physical" else TF)
    o, d, dL = _rays()
    params = mi.traverse(scene)
    keys = ["s0.interior_medium.sigma_t.data", "s1.interior_medium.sigma_t.data"]
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    ray = mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d))
    R = scene.integrator().renderer
    with pytest.warns(UserWarning, match="scale") if mode != "physical" else _nothing():
        R.backward(scene, ray, None, _columns(mi.Color3f, dL))
    by_shape = {g.shape_id: g for g in R.grids(scene)}
    grids = [by_shape["s0"], by_shape["s1"]]
    for key, grid in zip(keys, grids, strict=True):
        g = np.array(dr.grad(params[key]), dtype=np.float64).reshape(grid.data.shape)
        held = grid.data.copy()

        def loss(x, grid=grid, held=held):
            grid.data = x
            try:
                return _twin_loss(scene, o, d, dL, grids)
            finally:
                grid.data = held
        fd = _central(loss, held.astype(np.float64))
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"{mode} {key}: max|fd| {np.abs(fd).max():.4g}, error {err:.3g} of it")
        assert np.abs(fd).max() > 0.05
        assert err <= TOL, err


@pytest.mark.filterwarnings("ignore:the medium's scale")
# slow tier (session 35): [integrator0] (physical, 1.3 s cold); the default run keeps one of two media through
# mi.render in [integrator1], and each of two media's physical gradient against the twin in
# ::test_each_of_two_media_has_its_data_gradient_matching_the_twin
@pytest.mark.parametrize("integrator", [pytest.param({}, marks=pytest.mark.slow), TF])
def test_one_of_two_media_through_mi_render_matches_the_kernel(integrator):
    """dr.backward through mi.render (its render_backward) with the second medium's data alone asked: its
    gradient along a random direction within 2e-3 of a central difference of the kernel's images (1e-3 steps;
    measured 9e-5 physical, 1.4e-4 post), and the first medium's data gets none (no gradient enabled there)."""
    rng = np.random.default_rng(7)
    key = "s1.interior_medium.sigma_t.data"
    scene = _two_media(integrator, res=8)
    params = mi.traverse(scene)
    x0 = np.array(params[key])
    t = rng.uniform(-1, 1, x0.shape).astype(np.float32)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    w = rng.uniform(-1, 1, np.array(img).shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    rev = float(np.sum(np.array(dr.grad(params[key]), dtype=np.float64) * t))
    assert not dr.grad_enabled(params["s0.interior_medium.sigma_t.data"])

    def loss(x):
        s = _two_media(integrator, res=8)
        p = mi.traverse(s)
        p[key] = mi.TensorXf(x.astype(np.float32))
        p.update()
        return float(np.sum(np.array(mi.render(s, p, spp=2, seed=3), dtype=np.float64) * w))
    fd = (loss(x0 + 1e-3 * t) - loss(x0 - 1e-3 * t)) / 2e-3
    print(rev, fd)
    assert abs(fd) > 1e-3
    assert abs(rev - fd) <= 2e-3 * abs(fd)


def test_the_reverse_replay_of_two_media_launches_the_same_kernels_at_four_times_the_steps():
    """The replay pattern with several media: the kernels of the reverse mode do not grow with the steps
    (f = 1 and f = 4: the same count), its memory the loop state's."""
    o, d, dL = _rays()

    def kernels(f):
        scene = _two_media({"samples_per_voxel": f})
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            g = _backward(scene, "s1.interior_medium.sigma_t.data", o, d, dL)
            n = sum(1 for k in dr.kernel_history((dr.KernelType.JIT,)) if k.get("size", 0) > 1)
        assert np.abs(g).max() > 0.0
        return n
    counts = [kernels(1.0), kernels(4.0)]
    assert counts[0] == counts[1], counts


def _refusal(scene, keys, forward=False):
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    with pytest.raises(Exception) as info:
        img = mi.render(scene, params, spp=1)
        if forward:
            dr.forward_to(img)
        else:
            dr.backward(dr.sum(img, axis=None))
    cause = info.value
    while cause.__cause__ is not None:
        cause = cause.__cause__
    assert isinstance(cause, OptionError), cause
    return str(cause)


def test_what_several_media_do_not_take_is_refused_saying_what_is_supported():
    """The cases of several media not finished stay refused, each saying what is supported: a pre-integrated TF (forward
    mode and order='pre', refused here until review181: tests/test_review181.py), single scattering's forward mode (a
    sun with albedo 0.6; its reverse mode since review188), and a medium's albedo asked; the message names the asked
    parameters and says that one medium (in one shape or several shapes) is differentiated and one medium may be the
    interior of several shapes."""
    said = _refusal(_two_media({**TF, "order": "preintegrated"}), ["s1.interior_medium.sigma_t.data"], forward=True)
    assert "order='preintegrated'" in said and "reverse and forward" in said and "'s1'" in said, said
    # (single scattering: reverse mode since review188, tests/test_review188.py; forward mode refused)
    said = _refusal(_two_media({}, albedo=0.6, light=True), ["s0.interior_medium.sigma_t.data"], forward=True)
    assert "scatter light" in said and "reverse mode (dr.backward)" in said, said
    said = _refusal(_two_media({}, albedo=0.6, light=True), ["s0.interior_medium.albedo.value.value"])
    for what in ("one medium (in one shape or several shapes)", "one medium may be the interior of several shapes",
                 "prbvolpath"):
        assert what in said, (what, said)
    assert "several volumes" in said and "'albedo.value.value'" in said, said

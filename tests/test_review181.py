r"""review181: gradients of several media beyond each medium's sigma_t.data in reverse mode (issue 17).

Before, a scene of two media (each its own grid, each in its own shapes) differentiated only each medium's
``sigma_t.data`` in reverse mode, unshaded (review167); the integrator's TF arrays (``integrator.tf_points_color``,
``integrator.tf_points_alpha``), forward mode (``dr.forward_to``, ``dr.forward_from``), Phong shading and its
coefficients raised OptionError. Now the TF arrays and the Phong coefficients are attached in every volume's
gradient plan (the integrator's TF where no ``volume_tf`` replaces it), forward mode marches those plans by
``march_volumes`` with the tangents set, and shading='phong' is taken. The reverse mode's padded data copy is a leaf
of its own, folded to the tensor after the replay (``VolumeRenderer.media_padded_leaf``): through Dr.Jit's adjoint of
the padding gather inside the replay's loops a medium between two pieces of another, unasked medium got a wrong
gradient, physical and TF post alike (review167's reverse mode: 0.55 and 1.11 of the largest entry off), and with
Phong none on those rays (0 in place of 0.257, ...).

The scene: medium A (its own 4x5x6 grid) held by two spheres s0 and s2, medium B (another grid) by the sphere s1
between them, radius 0.4, centres along x; 40 rays, half from z = 3 (one sphere each at most, some miss all), half
from x = -3 along the centres' line (through A, B, A: two pieces of A on one ray, composited onto one state with
B's between them).

The twin: :func:`_twin_radiance` cuts each ray into the pieces inside the three spheres by the analytic float64
ray-sphere intersection (no kernel code), marches each with :func:`rcq.march.march_ref.march_ref` on its medium's
grid from the piece's start (review167's twin: the spheres lie strictly inside the grids' box, a piece's
segments are cut from its start) and composites them front to back in float64.

Tolerance (2e-4 of the largest central difference, the one-volume bound of tests/test_gradients.py): the kernel
works in float32, each sample's classification, shading and compositing a few tens of operations, each within
2^-24 = 6e-8 relative; a ray takes at most 2.4 / 0.5 x f = 5 samples in the spheres (f = 1: a voxel of 0.5, three
chords of 0.8) and a gradient entry sums the samples of 40 rays: at most 40 x 5 x 50 x 6e-8 = 6e-4 of the
largest term where every rounding had the same sign, about sqrt(1e4) x 6e-8 = 6e-6 as the roundings fall. The
central differences (float64, step 1e-4 on a loss smooth in each input: trilinear weights, a TF of two points
0 and 1 on data in [0.1, 0.9] with no kink, Phong's normals away from 0) err by h^2 |f'''| / 6 = 2e-9 of it.
Measured: 2e-7 to 2e-6.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from tests.test_review167 import ENV, SUN, TF, _central, _columns, _refusal, _sphere_interval

T = mi.ScalarTransform4f
RADIUS = 0.4
#: (centre, medium): A in s0 and s2, B in s1
SPHERES = [((-0.95, 0.0, 0.0), "A"), ((0.0, 0.05, 0.0), "B"), ((0.95, -0.05, 0.0), "A")]
TOL = 2e-4
KEY = {"A": "medA.sigma_t.data", "B": "s1.interior_medium.sigma_t.data"}
PHONG = {**TF, "shading": "phong"}

pytestmark = pytest.mark.filterwarnings("ignore:the medium's scale")


def _data(seed):
    return np.random.default_rng(seed).uniform(0.1, 0.9, (4, 5, 6)).astype(np.float32)


def _scene(integrator, res=4, sun=False, albedo=0.0, volume_tf=None):
    def medium(data, **extra):
        return {"type": "heterogeneous", "albedo": albedo, "scale": 2.0, **extra,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                            "to_world": T().translate([-1.5, -1, -1]).scale([3, 2, 2])}}
    integ = {"type": "raycast", **integrator}
    if volume_tf is not None:
        integ["volume_tf"] = volume_tf
    d = {"type": "scene", "integrator": integ,
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([1.5, 1, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
         "medA": medium(_data(1), id="medA"),
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": ENV.tolist()}}}
    if sun:
        d["sun"] = SUN
    for i, (c, m) in enumerate(SPHERES):
        d[f"s{i}"] = {"type": "sphere", "center": list(c), "radius": RADIUS, "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "medA"} if m == "A" else medium(_data(5))}
    return mi.load_dict(d)


def _rays(seed=2, n=40):
    """n rays: half from z = 3 towards z = 0 over the spheres, half from x = -3 along their centres' line."""
    rng = np.random.default_rng(seed)
    m = n // 2
    o = np.stack([rng.uniform(-1.3, 1.3, m), rng.uniform(-0.5, 0.5, m), np.full(m, 3.0)], 1)
    tgt = np.stack([rng.uniform(-1.3, 1.3, m), rng.uniform(-0.5, 0.5, m), np.zeros(m)], 1)
    o = np.concatenate([o, np.stack([np.full(n - m, -3.0), rng.uniform(-0.3, 0.3, n - m),
                                     rng.uniform(-0.3, 0.3, n - m)], 1)])
    tgt = np.concatenate([tgt, np.stack([np.full(n - m, 3.0), rng.uniform(-0.3, 0.3, n - m),
                                         rng.uniform(-0.3, 0.3, n - m)], 1)])
    d = tgt - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True), rng.uniform(-1, 1, (n, 3))


def _grids(scene):
    """The renderer's grids by medium: A the one held by two shapes."""
    return {("A" if len(g.shapes) > 1 else "B"): g for g in scene.integrator().renderer.grids(scene)}


def _twin_radiance(scene, o, d, grids, opts):
    """(n, 3) float64 radiance of the rays (see the module docstring); ``opts``: each medium's options."""
    lights, view = scene.integrator().renderer._lights_and_view(scene)
    n = len(o)
    C, Tr = np.zeros((n, 3)), np.ones(n)
    cuts = [_sphere_interval(o, d, c, RADIUS) for c, _ in SPHERES]
    order = np.argsort(np.stack([c[1] for c in cuts], 1), 1)
    for k in range(len(SPHERES)):
        # (review280: each sphere's k-th pieces of all rays in one call, each ray its own start and maxt)
        for s, (hit, t_in, t_out) in enumerate(cuts):
            i = np.nonzero(hit & (order[:, k] == s))[0]
            if not i.size:
                continue
            t0 = np.maximum(t_in[i], 0.0)
            m = SPHERES[s][1]
            Ci, Ti = march_ref(grids[m], opts[m], o[i] + t0[:, None] * d[i], d[i], maxt=t_out[i] - t0,
                               lights=lights, view=view)
            if Ci is not None:
                C[i] += Tr[i, None] * Ci
            Tr[i] *= Ti
    return C + Tr[:, None] * ENV


def _ray(o, d):
    return mi.Ray3f(_columns(mi.Point3f, o), _columns(mi.Vector3f, d))


def _backward(scene, keys, o, d, dL):
    """Each key's gradient of sum dL . L by ``VolumeRenderer.backward`` (as render_backward runs it)."""
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    scene.integrator().renderer.backward(scene, _ray(o, d), None, _columns(mi.Color3f, dL))
    out = {k: np.array(dr.grad(params[k]), dtype=np.float64) for k in keys}
    for k in keys:
        dr.disable_grad(params[k])
    params.update()
    return out


def _forward(scene, tangents: dict, o, d):
    """(n, 3) forward-mode derivative of the rays' radiance along ``tangents`` (key -> array): the gradient plan
    (one per volume) marched with the tangents set, as render_forward marches it."""
    params = mi.traverse(scene)
    for k in tangents:
        dr.enable_grad(params[k])
    params.update()
    for k, t in tangents.items():
        dr.set_grad(params[k], _typed(k, t))
    R = scene.integrator().renderer
    with dr.resume_grad():
        plans = R.gradient_plan(scene)
        L, _ = R.sample(scene, _ray(o, d), mi.Bool(True), None, plan=plans)
        dr.forward_to(L)
        out = np.array(dr.grad(L), dtype=np.float64).T
    for k in tangents:
        dr.disable_grad(params[k])
    params.update()
    return out


def _typed(key, v):
    v = np.asarray(v, dtype=np.float32)
    if key.endswith("data"):
        return mi.TensorXf(v.reshape(v.shape[:3] + (1,)) if v.ndim == 3 else v)
    return mi.Color3f(*v) if v.ndim == 2 else mi.Float(v)


def _twin_loss_of(scene, o, d, dL, key):
    """(x0, loss(x)): the twin's sum dL . L as a function of the traversed ``key`` (a medium's data, or an
    integrator TF array / Phong coefficient applied to every volume the integrator's options shade)."""
    R = scene.integrator().renderer
    grids, opts = _grids(scene), R.options
    if key.endswith("sigma_t.data"):
        grid = grids["A" if key == KEY["A"] else "B"]
        held = grid.data.copy()

        def loss(x):
            grid.data = x
            try:
                return float(np.sum(dL * _twin_radiance(scene, o, d, grids, {"A": opts, "B": opts})))
            finally:
                grid.data = held
        return held.astype(np.float64), loss
    kind = key.split(".", 1)[1]
    if kind == "tf_points_color":
        x0 = opts.tf.points[:, 1:4].T.copy()  # (3, K) as the Color3f array reads
    elif kind == "tf_points_alpha":
        x0 = opts.tf.points[:, 4].copy()
    else:
        x0 = np.array([float(getattr(opts.phong, kind))])

    def loss(x):
        value = x.T if kind == "tf_points_color" else (x if kind == "tf_points_alpha" else float(x[0]))
        o2 = opts.with_traversed({kind: value})
        return float(np.sum(dL * _twin_radiance(scene, o, d, grids, {"A": o2, "B": o2})))
    return x0.astype(np.float64), loss


# -- review167's reverse mode: a medium between two pieces of another ---------------------------------------------

# slow tier (session 34): the default run keeps B's data gradient between two pieces of A, and the planted fault
# (media_padded_leaf off), in tests/test_review181.py::test_a_medium_between_two_pieces_of_another_has_its_data_gradient
# [physical] (the same rays and checks); TF post's reverse replay over the same A, B, A rays in
# test_the_tf_arrays_of_two_media_match_the_twin (the planted fault in post mode in the slow tier alone)
@pytest.mark.parametrize("mode", ["physical", pytest.param("post", marks=pytest.mark.slow)])
def test_a_medium_between_two_pieces_of_another_has_its_data_gradient(mode, monkeypatch):
    """Medium B's data alone asked, its sphere between medium A's two (the rays along x cross A, B, A): review167's
    reverse mode (each medium's sigma_t.data, unshaded), whose replay took the gradient through Dr.Jit's adjoint of
    the padding gather inside its loops, gave B another gradient (measured along a random direction: physical
    +0.0662 where forward mode and the twin give -0.0369, TF post -0.0905 for -0.1459). Now, the padded copy a leaf
    folded after the replay (media_padded_leaf), within 2e-4 of the twin's largest central difference (measured
    3.6e-7 physical, 4.8e-7 post); with media_padded_leaf off the error is over 0.05 of it (measured 0.55 and
    1.11). review167's tests had two spheres, each ray crossing A then B: no piece of A after B's."""
    scene = _scene({} if mode == "physical" else TF)
    o, d, dL = _rays()
    key = KEY["B"]
    x0, loss = _twin_loss_of(scene, o, d, dL, key)
    g = _backward(scene, [key], o, d, dL)[key].reshape(x0.shape)
    fd = _central(loss, x0)
    err = np.abs(g - fd).max() / np.abs(fd).max()
    print(f"{mode}: max|fd| {np.abs(fd).max():.4g}, error {err:.3g} of it")
    assert np.abs(fd).max() > 0.05
    assert err <= TOL, err
    monkeypatch.setattr(type(scene.integrator().renderer), "media_padded_leaf", False)
    before = _backward(scene, [key], o, d, dL)[key].reshape(x0.shape)
    err_before = np.abs(before - fd).max() / np.abs(fd).max()
    print(f"{mode}, through the padding gather: error {err_before:.3g}")
    assert err_before > 0.05, err_before


# -- (1) the TF's arrays, reverse mode ---------------------------------------------------------------------------

# slow tier (session 36): [integrator.tf_points_alpha] (0.7 s cold); the default run keeps the opacities' reverse
# gradient against the twin in
# tests/test_review181.py::test_forward_mode_of_two_media_matches_the_twin_and_the_reverse_mode[post-alpha+data],
# both media's share of a TF array's gradient in [integrator.tf_points_color]
@pytest.mark.parametrize("key", ["integrator.tf_points_color",
                                 pytest.param("integrator.tf_points_alpha", marks=pytest.mark.slow)])
def test_the_tf_arrays_of_two_media_match_the_twin(key):
    """A user with two organs in two media fits the integrator's TF (``dr.enable_grad(params[key])``,
    ``dr.backward``). Before: through mi.render an OptionError ("gradients of a scene with several volumes
    (several media) are not supported (gradients enabled on 'tf_points_color')"; with a medium's data asked too,
    "... take each medium's sigma_t.data alone"), and ``VolumeRenderer.backward`` called as render_backward calls
    it an IndexError ("list index out of range": the asked keys read as ``sigma_t.data@i``). Now the reverse
    gradient of the TF's colours or opacities is within 2e-4 of the largest central difference of the float64 twin
    (measured 3.5e-7 colours, 2.2e-7 opacities), and it is both media's: the twin with medium B's TF held differs
    from it by over 0.1 of its largest entry."""
    scene = _scene(TF)
    o, d, dL = _rays()
    g = _backward(scene, [key], o, d, dL)[key]
    x0, loss = _twin_loss_of(scene, o, d, dL, key)
    fd = _central(loss, x0)
    err = np.abs(g.reshape(fd.shape) - fd).max() / np.abs(fd).max()
    print(f"{key}: max|fd| {np.abs(fd).max():.4g}, error {err:.3g} of it")
    assert np.abs(fd).max() > 0.05
    assert err <= TOL, err
    # medium B's share: the TF moved in A alone
    R = scene.integrator().renderer
    grids, opts = _grids(scene), R.options
    kind = key.split(".", 1)[1]

    def loss_a(x):
        o2 = opts.with_traversed({kind: x.T if kind == "tf_points_color" else x})
        return float(np.sum(dL * _twin_radiance(scene, o, d, grids, {"A": o2, "B": opts})))
    fd_a = _central(loss_a, x0)
    assert np.abs(fd_a - fd).max() > 0.1 * np.abs(fd).max()


def test_volume_tf_keeps_the_integrator_tf_out_of_its_volume():
    """``volume_tf`` gives s1 (medium B) its own TF: the integrator's TF colours reach medium A alone. Their
    gradient is the twin's with B's TF held (within 2e-4; measured 3e-7); a scene where volume_tf gives every
    volume its own TF refuses them, naming volume_tf."""
    own = '{"s1": {"tf": "linear", "tf_points": "0 0.9 0.1 0.1 0.6; 1 0.1 0.9 0.2 0.4"}}'
    scene = _scene(TF, volume_tf=own)
    o, d, dL = _rays()
    key = "integrator.tf_points_color"
    g = _backward(scene, [key], o, d, dL)[key]
    R = scene.integrator().renderer
    grids, opts = _grids(scene), R.options
    b_opts = opts.for_volume("s1")
    assert b_opts is not opts

    def loss(x):
        return float(np.sum(dL * _twin_radiance(scene, o, d, grids,
                                                {"A": opts.with_traversed({"tf_points_color": x.T}), "B": b_opts})))
    fd = _central(loss, opts.tf.points[:, 1:4].T.astype(np.float64))
    err = np.abs(g.reshape(fd.shape) - fd).max() / np.abs(fd).max()
    print(f"volume_tf: error {err:.3g}")
    assert np.abs(fd).max() > 0.05 and err <= TOL, err
    every = ('{"s0": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 1"}, '
             '"s1": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 1"}}')
    said = _refusal(_scene(TF, volume_tf=every), [key])
    assert "volume_tf" in said and "integrator.tf_points_color" in said, said


# -- (2) forward mode ---------------------------------------------------------------------------------------------

# slow tier (session 34): the default run keeps a TF array's forward mode against the twin and the reverse mode in
# tests/test_review181.py::test_forward_mode_of_two_media_matches_the_twin_and_the_reverse_mode[post-alpha+data]
# (the opacities with B's data), the colours' reverse gradient in test_the_tf_arrays_of_two_media_match_the_twin
@pytest.mark.parametrize("integrator,keys", [
    ({}, [KEY["A"], KEY["B"]]),
    (TF, [KEY["A"], KEY["B"]]),
    pytest.param(TF, ["integrator.tf_points_color"], marks=pytest.mark.slow),
    (TF, ["integrator.tf_points_alpha", KEY["B"]]),
], ids=["physical-data", "post-data", "post-colour", "post-alpha+data"])
def test_forward_mode_of_two_media_matches_the_twin_and_the_reverse_mode(integrator, keys):
    """Forward mode (tangents set on the inputs, the gradient plan marched: what render_forward does). Before:
    OptionError "a forward-mode derivative (dr.forward) of a scene with several volumes ... is not supported".
    Now the derivative of sum dL . L along random tangents is within 2e-4 of the twin's central difference
    along them (measured 1e-7 to 6e-7) and within 1e-5 of the reverse gradients' dot product with them."""
    scene = _scene(integrator)
    o, d, dL = _rays()
    rng = np.random.default_rng(11)
    params = mi.traverse(scene)
    t = {k: rng.uniform(-1, 1, np.array(params[k]).shape) for k in keys}
    fwd = float(np.sum(dL * _forward(scene, t, o, d)))
    rev = _backward(scene, keys, o, d, dL)
    rev = sum(float(np.sum(rev[k] * t[k].reshape(rev[k].shape))) for k in keys)
    losses = {k: _twin_loss_of(scene, o, d, dL, k) for k in keys}
    # the derivative along all tangents at once is the sum of each input's own along its tangent (the others
    # held): each key's twin loss moves its input alone
    h = 1e-4
    fd = 0.0
    for k in keys:
        x0, loss = losses[k]
        tk = t[k].reshape(x0.shape)
        fd += (loss(x0 + h * tk) - loss(x0 - h * tk)) / (2 * h)
    print(f"{keys}: fwd {fwd:+.6e} rev {rev:+.6e} twin {fd:+.6e}")
    assert abs(fd) > 0.01
    assert abs(fwd - fd) <= TOL * abs(fd)
    assert abs(fwd - rev) <= 1e-5 * abs(fd)


# slow tier (session 35): [forward_from]; the default run keeps two media's forward mode through mi.render in
# [forward_to], and dr.forward(params[key]) after mi.render (forward_from) in
# tests/test_forward_mode.py::test_the_tangent_set_after_the_render_as_mitsubas_tutorial_does
@pytest.mark.parametrize("call", ["forward_to", pytest.param("forward_from", marks=pytest.mark.slow)])
def test_forward_mode_through_mi_render_equals_the_reverse_mode(call):
    """Through mi.render: ``dr.forward_to(img)`` with tangents set on medium B's data and the TF's opacities, or
    ``dr.forward(params[key])`` (Dr.Jit's forward_from) of medium A's data, equals the reverse gradient's dot
    product with the same tangents (within 1e-5; measured 1e-7) and a central difference of the kernel's images
    (1e-3 steps: within 2e-3, review167's bound; measured 3e-5 to 4e-4). Before: OptionError."""
    rng = np.random.default_rng(5)
    keys = [KEY["B"], "integrator.tf_points_alpha"] if call == "forward_to" else [KEY["A"]]
    scene = _scene(TF, res=8)
    params = mi.traverse(scene)
    x0 = {k: np.array(params[k]) for k in keys}
    t = {k: (rng.uniform(-1, 1, x0[k].shape) if call == "forward_to" else np.ones(x0[k].shape)).astype(np.float32)
         for k in keys}
    w = rng.uniform(-1, 1, (8, 8, 3)).astype(np.float32)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    rev = sum(float(np.sum(np.array(dr.grad(params[k]), dtype=np.float64) * t[k])) for k in keys)
    scene = _scene(TF, res=8)
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    if call == "forward_to":
        img = mi.render(scene, params, spp=2, seed=3)
        for k in keys:
            dr.set_grad(params[k], _typed(k, t[k]))
        dr.forward_to(img)
        fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
    else:
        img = mi.render(scene, params, spp=2, seed=3)
        dr.forward(params[keys[0]])
        fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))

    def loss(s):
        sc = _scene(TF, res=8)
        p = mi.traverse(sc)
        for k in keys:
            p[k] = _typed(k, x0[k] + s * t[k])
        p.update()
        return float(np.sum(np.array(mi.render(sc, p, spp=2, seed=3), dtype=np.float64) * w))
    fd = (loss(1e-3) - loss(-1e-3)) / 2e-3
    print(f"{call}: fwd {fwd:+.6e} rev {rev:+.6e} fd {fd:+.6e}")
    assert abs(fd) > 1e-2
    assert abs(fwd - rev) <= 1e-5 * abs(fwd)
    assert abs(fwd - fd) <= 2e-3 * abs(fd)


# -- (3) Phong shading ---------------------------------------------------------------------------------------------

# slow tier (session 34): the default run keeps Phong-shaded gradients in
# tests/test_review181.py::test_phong_shaded_media_have_their_gradients[s1.interior_medium.sigma_t.data] (a
# medium's data through values and normals, and the planted fault), [integrator.diffuse] (a coefficient in full,
# the same code as specular's) and [integrator.tf_points_alpha] (post-classified Phong's TF arrays: the default
# run's only case of them since test_gradients' Phong data-and-TF case is slow), medium A's data (unshaded) in
# test_pre_classified_media_have_their_gradients[medA.sigma_t.data-pre]
@pytest.mark.parametrize("key", [pytest.param(KEY["A"], marks=pytest.mark.slow), KEY["B"], "integrator.diffuse",
                                 pytest.param("integrator.specular", marks=pytest.mark.slow),
                                 "integrator.tf_points_alpha"])
def test_phong_shaded_media_have_their_gradients(key, monkeypatch):
    """shading='phong' with a sun, two media: each medium's data (through the samples' values and normals), the
    Phong coefficients and the TF. Before: OptionError "... is shaded (shading='phong')". Now the reverse gradient
    along a random direction (the data: one of 120 entries' directions, their central differences in full cost
    minutes) or in full (a coefficient, the TF's 2 opacities) is within 2e-4 of the twin's central difference
    (measured 3.9e-6 A's data and 7.9e-7 B's along their directions, 1.2e-9 diffuse, 1.7e-6 specular, 2.0e-7
    opacities), and forward mode along it within 1e-5 of it. B's data with the padded copy's adjoint through the
    padding gather inside the loops (media_padded_leaf off, the code before in reverse mode) is off: 0 on the rays
    through A, B, A (measured -0.811 against the twin's -1.121 along this direction; -0.113 against 1.005 along
    another)."""
    scene = _scene(PHONG, sun=True)
    o, d, dL = _rays()
    x0, loss = _twin_loss_of(scene, o, d, dL, key)
    g = _backward(scene, [key], o, d, dL)[key].reshape(x0.shape)
    rng = np.random.default_rng(4)
    if key.endswith("data"):
        t = rng.uniform(-1, 1, x0.shape)
        h = 1e-4
        fd = (loss(x0 + h * t) - loss(x0 - h * t)) / (2 * h)
        rev = float(np.sum(g * t))
        fwd = float(np.sum(dL * _forward(scene, {key: t}, o, d)))
        err = abs(rev - fd) / abs(fd)
    else:
        t = np.ones(x0.shape)
        full = _central(loss, x0)
        fd = float(np.sum(full * t))
        rev = float(np.sum(g * t))
        fwd = float(np.sum(dL * _forward(scene, {key: t}, o, d)))
        err = np.abs(g - full).max() / np.abs(full).max()
    print(f"{key}: rev {rev:+.6e} fwd {fwd:+.6e} twin {fd:+.6e} error {err:.3g}")
    assert abs(fd) > 0.05
    assert err <= TOL, err
    assert abs(fwd - rev) <= 1e-5 * abs(fd)
    if key == KEY["B"]:
        monkeypatch.setattr(type(scene.integrator().renderer), "media_padded_leaf", False)
        before = float(np.sum(_backward(scene, [key], o, d, dL)[key].reshape(x0.shape) * t))
        print(f"padding gather's adjoint in the loops: {before:+.6e}")
        assert abs(before - fd) > 0.1 * abs(fd)


# -- (4) pre-classified order --------------------------------------------------------------------------------------

_PRE = {"pre": ({**TF, "order": "pre"}, False), "goss": ({**TF, "order": "pre", "interpolation": "goss"}, False),
        "pre-phong": ({**PHONG, "order": "pre"}, True)}
#: (session 34) the default run's diagonal: each order once, each key once (the others in the slow tier)
_PRE_DEFAULT = {("pre", KEY["A"]), ("goss", KEY["B"]), ("pre-phong", "integrator.tf_points_color")}


# slow tier (session 34): the default run keeps each order's gradients and each key's in
# tests/test_review181.py::test_pre_classified_media_have_their_gradients[medA.sigma_t.data-pre],
# [s1.interior_medium.sigma_t.data-goss], [integrator.tf_points_color-pre-phong] (the same code per order and key)
@pytest.mark.parametrize("integrator,sun,key", [
    pytest.param(*_PRE[o], k, id=f"{k}-{o}", marks=() if (o, k) in _PRE_DEFAULT else pytest.mark.slow)
    for o in _PRE for k in (KEY["A"], KEY["B"], "integrator.tf_points_color")])
def test_pre_classified_media_have_their_gradients(integrator, sun, key):
    """order='pre' (each volume's grid classified, then interpolated; Goss's opacity-weighted colours; Phong shading
    the voxels for the view): each medium's data and the TF's colours. Before: OptionError "... is rendered with
    order='pre'". Now the reverse gradient along a random direction is within 2e-4 of the twin's central difference
    along it (the twin classifies the voxels in float64, rcq.volume.classify's classify_voxels_ref; measured 4.5e-8
    to 2.1e-6), and forward mode along it within 1e-5 of it."""
    scene = _scene(integrator, sun=sun)
    o, d, dL = _rays()
    x0, loss = _twin_loss_of(scene, o, d, dL, key)
    t = np.random.default_rng(4).uniform(-1, 1, x0.shape)
    rev = float(np.sum(_backward(scene, [key], o, d, dL)[key].reshape(x0.shape) * t))
    fwd = float(np.sum(dL * _forward(scene, {key: t}, o, d)))
    h = 1e-4
    fd = (loss(x0 + h * t) - loss(x0 - h * t)) / (2 * h)
    print(f"{integrator.get('interpolation', '')}{integrator.get('shading', '')} {key}: rev {rev:+.6e} "
          f"fwd {fwd:+.6e} twin {fd:+.6e} ({abs(rev - fd) / abs(fd):.2g})")
    assert abs(fd) > 0.01
    assert abs(rev - fd) <= TOL * abs(fd)
    assert abs(fwd - rev) <= 1e-5 * abs(fd)


# -- what stays refused ---------------------------------------------------------------------------------------------

@pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium")
def test_what_several_media_do_not_take_is_refused_saying_what_is_supported():
    """Still refused by mi.render before the forward render (a backward or a forward derivative to follow), the message
    saying what several media take now (each medium's data, the TF's and Phong's arrays, reverse and forward, physical
    absorption or a post- or pre-classified TF, unshaded or Phong): a pre-integrated TF, error_target, and single
    scattering's forward mode (a sun, albedo 0.6; its reverse mode since review188). Before, the message said "in
    reverse mode" and "unshaded"."""
    # (session 36: each refusal once, the two modes across them, 1.4 s cold before for all four)
    for integ, kw, why, forward in (({**TF, "order": "preintegrated"}, {}, "order='preintegrated'", False),
                                    ({**TF, "error_target": 0.01}, {}, "error_target=0.01", True)):
        said = _refusal(_scene(integ, **kw), [KEY["B"]], forward=forward)
        for what in (why, "reverse and forward", "Phong", "tf_points_color", "prbvolpath",
                     "one medium may be the interior of several shapes", "single scattering"):
            assert what in said, (what, said)
    # single scattering (a sun, albedo 0.6): reverse mode since review188 (tests/test_review188.py), forward refused
    said = _refusal(_scene({}, sun=True, albedo=0.6), [KEY["B"]], forward=True)
    assert "scatter light" in said and "reverse mode (dr.backward)" in said, said


# slow tier (session 36): 1.1 s cold; the default run keeps two media's reverse replay launching the same kernels at
# four times the steps (their data's gradient) in
# tests/test_review167.py::test_the_reverse_replay_of_two_media_launches_the_same_kernels_at_four_times_the_steps,
# and the TF arrays' reverse gradient of two media in ::test_the_tf_arrays_of_two_media_match_the_twin
@pytest.mark.slow
def test_the_reverse_replay_of_the_tf_arrays_launches_the_same_kernels_at_four_times_the_steps():
    """The replay pattern with the TF's arrays of several media: the kernels of the reverse mode do not grow with
    the steps (f = 1 and f = 4: the same count), its memory the loop state's."""
    o, d, dL = _rays()

    def kernels(f):
        scene = _scene({**TF, "samples_per_voxel": f})
        dr.kernel_history()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            g = _backward(scene, ["integrator.tf_points_alpha", KEY["B"]], o, d, dL)
            n = sum(1 for k in dr.kernel_history((dr.KernelType.JIT,)) if k.get("size", 0) > 1)
        assert all(np.abs(v).max() > 0.0 for v in g.values())
        return n
    counts = [kernels(1.0), kernels(4.0)]
    assert counts[0] == counts[1], counts

r"""review98: the shape walk of a shaped medium's derivative runs inside the march's kernel, not as a kernel of its own.

A ``heterogeneous`` medium in a shape that is not its grid's box (a turned 12-triangle ``cube`` mesh, a torus
mesh) is marched over each ray's pieces inside the shape; since review93/97 the number of pieces is guessed
and the walk's count scheduled, to be computed in the march's kernel and read after it. In the forward-mode
derivative (``dr.forward_to`` through ``mi.render``) and the backward pass that marches its primal again
(``primal_rays = False``), the march gathers from the gradient plan's padded grid, a lazy ``dr.gather`` of the
scene's tensor: the march's first gather of it evaluated it while the march was being traced, and Dr.Jit's
evaluation runs every scheduled variable with it, the walk's count too. So the walk ran as a kernel of its own
first (444 IR operations at 64^2, about 6.5 ms on the cube at 256^2, review97). Now the padded array is
evaluated when the plan is made (``DataLookup.attached``), and the walk is traced into the march's kernel (one
op more there). The images and derivatives are the same bit for bit (checked against the tree before on the
cube, sphere and torus, forward and backward: BENCHMARKS.md "review98"); here against the pieces counted first
(``guess_pieces = False``, a walk of its own by design).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

W, H = 16, 12
T = mi.ScalarTransform4f
DATA = "medium_shape.interior_medium.sigma_t.data"


def _scene(kind, tmp_path):
    """A 9x10x8 random absorbing grid (scale 3, turned) in shape ``kind``, a 40 degree camera, a constant sky."""
    if kind == "cube":
        shape = {"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])}
    else:
        from rcq.scenes.generate import torus_obj

        shape = {"type": "obj", "filename": torus_obj(str(tmp_path / "torus.obj"), R=0.55, r=0.3),
                 "to_world": T().rotate([1, 0, 0], 80)}
    data = np.random.default_rng(3).uniform(0, 1, (9, 10, 8)).astype(np.float32)
    shape["bsdf"] = {"type": "null"}
    shape["interior"] = {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                     "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30)
                                     .translate([-0.8, -0.8, -0.8]).scale(1.6)}}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": shape})


def _derivative(scene, kind, guess=True):
    """(the derivative, the ray-wide kernels of more than 100 IR operations it launched after its image was
    evaluated: their operation counts). forward: along a fixed tangent; backward: primal_rays off, of sum(img^2)."""
    scene.integrator().renderer.guess_pieces = guess
    scene.integrator().primal_rays = kind != "backward"
    params = mi.traverse(scene)
    params.keep([DATA])
    dr.enable_grad(params[DATA])
    params.update()
    # the history on before mi.render: switched on after it, none of the derivative's kernels were recorded
    # (dr.flag(KernelHistory) read False inside raycast's render_backward / render_forward: measured)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        img = mi.render(scene, params, seed=5)
        tangent = mi.TensorXf(np.random.default_rng(4).uniform(-1, 1, params[DATA].shape).astype(np.float32))
        dr.eval(img, tangent)
        dr.kernel_history_clear()
        if kind == "forward":
            dr.set_grad(params[DATA], tangent)
            dr.forward_to(img)
            g = dr.grad(img)
        else:
            dr.backward(dr.sum(img * img, axis=None))
            g = dr.grad(params[DATA])
        dr.eval(g)
        hist = dr.kernel_history((dr.KernelType.JIT,))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    dr.disable_grad(params[DATA])
    big = [int(k["operation_count"]) for k in hist if int(k["size"]) == W * H and int(k["operation_count"]) > 100]
    return np.array(g), big


# slow tier (session 35): [cube-forward] and [torus-backward]; the default run keeps each shape and each direction
# once, in [cube-backward] and [torus-forward]
@pytest.mark.parametrize("shape, kind", [pytest.param("cube", "forward", marks=pytest.mark.slow), ("cube", "backward"),
                                         ("torus", "forward"),
                                         pytest.param("torus", "backward", marks=pytest.mark.slow)])
def test_walk_inside_the_march_kernel(shape, kind, tmp_path, one_thread):
    """A user differentiates the image of a medium in a cube mesh or a torus through ``mi.render``, forward
    (``dr.forward_to``) or backward with ``primal_rays = False``. Before: three ray-wide kernels of more than
    100 ops, the first the shape's walk alone (421 ops; its count, evaluated because the march's trace evaluated
    the padded grid), then the march (717 forward, 722 backward) and the derivative (1078, 470: the cube here).
    Now two: the march with the walk inside it (718, 723: one op more) and the derivative (1078, 470). The
    derivative is bit for bit the one with the pieces counted first (guess_pieces off: three kernels there, its
    count read back by design; one thread: the same order of the gradient's scatter-adds).

    review143: forward mode takes the rays' derivative (``dr.forward_to(L)``) and splats it, with no primal image:
    its two ray-wide kernels are now the walk (421 ops) and the derivative with the march in it (1093; 1615 the
    torus), whether the pieces are guessed or counted (before: the march with the walk, 753, and the derivative,
    1113; counted, three)."""
    scene = _scene(shape, tmp_path)
    _derivative(scene, kind)  # traced and compiled once
    g, kernels = _derivative(scene, kind)
    g_counted, kernels_counted = _derivative(scene, kind, guess=False)
    assert len(kernels) == 2, kernels
    if kind == "forward":  # no primal march (review143): the walk and the derivative, guessed or counted
        assert kernels_counted == kernels, (kernels, kernels_counted)
    else:
        assert len(kernels_counted) == 3, kernels_counted  # the count's walk is a kernel of its own there
    assert np.any(g != 0.0)
    assert np.array_equal(g, g_counted)

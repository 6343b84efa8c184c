"""Session 15's own fixes (the lead's), each with the user's steps.

``rcq scenes -o DIR`` ended by suggesting ``rcq render demo``: a name alone renders the packaged copy of
the scene, so a user who edited ``DIR/demo.xml`` and followed the suggestion rendered the unedited scene
(review77's note). The suggestion now renders the written file, and says what a name alone renders.
"""

from __future__ import annotations

import os
import shlex

import numpy as np
import pytest

import rcq.cli


def test_scenes_suggests_rendering_the_written_file(tmp_path, capsys):
    folder = tmp_path / "my scenes"
    assert rcq.cli.main(["scenes", "-o", str(folder)]) == 0
    out = capsys.readouterr().out
    written = os.path.join(str(folder), "demo.xml")
    assert os.path.isfile(written)
    assert f"rcq render {shlex.quote(written)} -o" in out  # a folder with a space: quoted, to copy
    assert "rcq render demo -o" not in out  # a name alone is not what to run on an edited folder


# --------------------------------------------------------------------------------------------------------------
# The float64 twin follows the kernel's far_clip rule (review72's note)
#
# Session 14 made the kernel end only the camera ray's first segment at its maxt (volpath's rule: a ray that
# reaches the box's entry face before maxt marches the whole box; from inside the box, maxt cuts it), but
# march_ref still cut every ray at min(t_far, maxt): for rays from outside with maxt past the entry face the
# twin and the kernel disagreed (T = exp(-0.75) against exp(-1) below).

def _clipped_scene(origin_z, far_clip):
    import mitsuba as mi

    from tests.conftest import grid_scene

    sensor = {"type": "orthographic", "near_clip": 0.01, "far_clip": far_clip,
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, origin_z], target=[0, 0, origin_z - 1],
                                                        up=[0, 1, 0]) @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
              "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    # sigma_t 0.5 everywhere in the cube [-1, 1]^3, a unit environment: each pixel is the ray's T
    d = grid_scene(np.full((8, 8, 8), 0.5, np.float32), sensor=sensor, env=[1.0, 1.0, 1.0],
                   integrator={"type": "raycast", "samples_per_voxel": 4.0})
    if abs(origin_z) < 1.0:  # a camera inside the medium names it (volpath's rule; else its rays see none of it)
        d["fog"] = d["cube"].pop("interior")
        d["cube"]["interior"] = {"type": "ref", "id": "fog"}
        sensor["medium"] = {"type": "ref", "id": "fog"}
    return d


@pytest.mark.parametrize("origin_z, far_clip, expected_T", [
    # from outside (z = 5): the entry face at t = 4 - 0.01 lies before maxt = 5.5 - 0.01, so the whole box
    # (length 2) is crossed: T = exp(-0.5 * 2)
    (5.0, 5.5, np.exp(-1.0)),
    # from outside, the entry face beyond maxt: nothing is crossed
    (5.0, 3.5, 1.0),
    # from inside (z = 0.5): the box is cut at maxt = 0.8 - 0.01 (Mitsuba's orthographic ray starts at the
    # near plane, t counted from there): T = exp(-0.5 * 0.79)
    (0.5, 0.8, np.exp(-0.5 * 0.79)),
])
def test_twin_follows_the_kernels_far_clip(origin_z, far_clip, expected_T):
    import mitsuba as mi

    from rcq.march.march_ref import march_ref
    from rcq.volume.grid import find_grid

    scene = mi.load_dict(_clipped_scene(origin_z, far_clip))
    image = np.array(mi.render(scene, spp=1))[..., 0]
    # the twin on the centre rays of the same pixels: o on the near plane, d = -z, maxt = far - near
    o = np.array([[0.0, 0.0, origin_z - 0.01]])
    d = np.array([[0.0, 0.0, -1.0]])
    _, T_twin = march_ref(find_grid(scene), scene.integrator().options, o, d, maxt=far_clip - 0.01)
    assert T_twin[0] == pytest.approx(expected_T, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(image, expected_T, rtol=2e-6, atol=1e-7)


# --------------------------------------------------------------------------------------------------------------
# params.update() that changes nothing leaves the options as they were (review82's note)
#
# A TF's points given as 0.3 or 0.7 are not float32 numbers; mi.traverse shows them as float32 arrays, and
# params.update() used to write those float32 values back into the options, so the next image moved by an ulp
# although the user changed nothing (review82 measured 1.19e-7). Now a parameter whose float32 value is the
# option's rounding keeps the option; a real change still applies.

def test_an_update_that_changes_nothing_keeps_the_options_bits():
    import drjit as dr
    import mitsuba as mi

    from tests.conftest import grid_scene

    data = np.random.default_rng(15).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    pts = "0 0 0 0 0; 0.3 0.7 0.1 0.9 0.3; 1 1 1 1 0.7"
    scene = mi.load_dict(grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": pts},
                                    res=(16, 16), env=[0.1, 0.1, 0.1]))
    before_pts = np.array(scene.integrator().options.tf.points, dtype=np.float64)
    assert not np.array_equal(before_pts.astype(np.float32).astype(np.float64), before_pts)  # 0.3 is no float32
    before = np.array(mi.render(scene, spp=1, seed=3))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("tf_points_alpha"))
    dr.enable_grad(params[key])
    params.update()
    after_pts = np.array(scene.integrator().options.tf.points, dtype=np.float64)
    assert np.array_equal(after_pts, before_pts)
    with dr.suspend_grad():
        assert np.array_equal(np.array(mi.render(scene, spp=1, seed=3)), before)
    dr.disable_grad(params[key])
    params[key] = mi.Float([0.0, 0.5, 0.7])  # a real change: applied
    params.update()
    np.testing.assert_allclose(np.array(scene.integrator().options.tf.points)[:, 4], [0.0, 0.5, 0.7], rtol=1e-7)


# --------------------------------------------------------------------------------------------------------------
# RCQ_STOP_GRACE_S=nan or a negative value meant no grace at all (review84's note): a Ctrl-C during any render
# then ended the process at once, without the render unwinding. Now it is refused with a warning naming the
# variable, and the default grace is used.

@pytest.mark.parametrize("value", ["nan", "-1"])
def test_a_stop_grace_that_is_no_duration_is_refused_with_a_warning(value, monkeypatch, capsys):
    import signal

    seen = {}

    def watch(r, grace, ended=None):  # the watcher thread's target, recorded instead of run (ended: session 36)
        seen["grace"] = grace
        os.close(r)

    monkeypatch.setenv("RCQ_STOP_GRACE_S", value)
    monkeypatch.setattr(rcq.cli, "_watch_signals", watch)
    if signal.set_wakeup_fd(-1) != -1:  # (someone holds the wakeup fd: the watcher would not start)
        pytest.skip("the wakeup fd is in use")
    with rcq.cli._stuck_renders_stopped():
        pass
    assert seen["grace"] == rcq.cli.STOP_GRACE_S
    assert "RCQ_STOP_GRACE_S" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------------------------
# compare's null-collision total leaves out the camera rays an opaque shape stops (review84's note)
#
# review84 made rcq render's dense-medium warning drop the camera rays volpath ends before any medium (an
# opaque shape first); compare's estimate (dense_medium_check) still counted them in its total, and an error in
# the estimate would have stopped the comparison. A diffuse wall over the left half of the view: the total is
# now half of the unblocked scene's (every pixel's ray crosses the same values, which vary along the rays only).

def test_compares_null_collision_total_leaves_out_rays_a_wall_stops():
    import mitsuba as mi

    from rcq.analysis.compare import dense_medium_check
    from tests.conftest import grid_scene

    def scene(wall):
        # values varying along z alone (a uniform grid makes no null collisions: sigma_t is the majorant): every
        # pixel's ray (along -z) crosses the same values
        data = np.broadcast_to(np.linspace(0.1, 1.0, 8, dtype=np.float32)[:, None, None], (8, 8, 8)).copy()
        d = grid_scene(data, res=(8, 8))
        if wall:  # x in [-1, 0], in front of the cube (z = 3; the camera at z = 5 looks down -z)
            d["wall"] = {"type": "rectangle", "bsdf": {"type": "diffuse"},
                         "to_world": mi.ScalarTransform4f().translate([-0.5, 0.0, 3.0]).scale([0.5, 1.0, 1.0])}
        sc = mi.load_dict(d)
        return sc, sc.integrator().renderer.grids(sc)

    (open_sc, g1), (walled, g2) = scene(False), scene(True)
    mask = np.ones((8, 8), bool)
    t_open = dense_medium_check(open_sc, g1, mask, True, None)["total"]
    t_wall = dense_medium_check(walled, g2, mask, True, None)["total"]
    assert t_open > 0.0
    assert t_wall == pytest.approx(0.5 * t_open, rel=1e-6)


# --------------------------------------------------------------------------------------------------------------
# Every test's `python -c` / `python -m` child starts outside the checkout
#
# `run.sh test` tests an installed wheel; a child interpreter started with -c or -m puts its working folder
# first on sys.path, and the suite runs from the checkout, whose rcq/ (without plugins/ and scenes/ installed
# into it) then hides the wheel: three reviews of this session wrote such children (review74, review80,
# review84), which passed in an editable checkout and failed in the fresh clone (seven failures; this check
# finds review74's and review84's, not review80's cwd=None default). A child run as `python script.py` has the
# script's folder first instead, and is not concerned.

def test_test_children_started_with_c_or_m_name_a_working_folder():
    import ast
    import pathlib

    tests = pathlib.Path(__file__).resolve().parent
    missing = []
    for path in sorted(tests.rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        if "sys.executable" not in text or "subprocess" not in text:
            continue  # (session 35: no call this looks for, unparsed; most files, 2.7 s parsing them all)
        for node in ast.walk(ast.parse(text)):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "subprocess"
                    and node.func.attr in ("run", "Popen", "check_output", "check_call", "call") and node.args):
                continue
            argv = ast.unparse(node.args[0])
            if "sys.executable" in argv and ("'-c'" in argv or "'-m'" in argv) \
                    and not any(k.arg == "cwd" for k in node.keywords):
                missing.append(f"{path.relative_to(tests)}:{node.lineno}")
    assert missing == [], f"subprocess children without cwd= (they would import the checkout's rcq): {missing}"


# --------------------------------------------------------------------------------------------------------------
# The final states kept for mi.render's gradient have a cap (review83's note)
#
# review71 keeps each image's final state (28 bytes a ray) until its backward pass; a loss over many large views
# rendered before one backward held them all (117 MB a 512^2 x 16 spp view, none freed before the backward).
# RaycastIntegrator.keep_final_bytes caps their sum: an image rendered past it keeps none, and its backward
# pass marches its rays again (3 marches instead of 2), with the same gradient.

def test_kept_final_states_stay_under_their_cap():
    import drjit as dr
    import mitsuba as mi

    from tests.test_review71 import TF, _counted, _params, _scene, _weights

    def two_views(cap):
        scene = _scene(TF, two_sensors=True)
        integrator = scene.integrator()
        integrator.keep_final_bytes = cap
        n = _counted(scene)
        params = _params(scene, ["data"])
        a = mi.render(scene, params, seed=5)
        b = mi.render(scene, params, sensor=1, seed=6)
        dr.backward(dr.sum(a * _weights(seed=1), axis=None) + dr.sum(b * _weights(seed=2), axis=None))
        grad = np.array(dr.grad(params["cube.interior_medium.sigma_t.data"]), dtype=np.float64)
        return n[0], grad

    # 10 x 8 pixels: 2 spp on sensor 0, 3 on sensor 1: 160 and 240 rays, 36 bytes each (5760 and 8640 bytes:
    # 28, and since review87 8 more for each ray's piece inside the cube, which is not the grid's box here)
    # (session 36: the uncapped run, both states kept, 4 marches, the gradient the two images' own, is
    # tests/test_review71.py::test_two_renders_then_one_backward_of_both; here the capped runs against each other:
    # measured 0 to 2.4e-7 of the largest entry apart over three runs, LLVM's threaded scatter-adds)
    marches_one, grad_one = two_views(6000)  # room for the first image's state alone
    marches_none, grad_none = two_views(0)
    assert (marches_one, marches_none) == (5, 6)
    assert np.abs(grad_none).max() > 0.0
    np.testing.assert_allclose(grad_one, grad_none, rtol=0, atol=1e-6 * np.abs(grad_none).max())

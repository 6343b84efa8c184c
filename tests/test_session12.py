"""The lead's fixes of session 12 (each test fails without its fix)."""

import drjit as dr
import mitsuba as mi
import numpy as np

import rcq.plugins  # noqa: F401  (registers raycast)


def _sun(env, seed: int = 3, n: int = 1 << 14):
    """The brightest radiance among 2^14 directions the emitter draws from random points (another seed and
    other points than environment_bound's stratified ones), and its direction."""
    s = mi.load_dict({"type": "independent"})
    s.seed(seed, n)
    ds, _ = env.sample_direction(dr.zeros(mi.Interaction3f, n), s.next_2d())
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.wi = -ds.d
    si.t = dr.inf
    rad = np.asarray(env.eval(si), np.float64).max(axis=0)
    k = int(np.argmax(rad))
    return float(rad[k]), np.asarray(ds.d, np.float64)[:, k]


def _sun_scene(bits: int, compositing: str, sun):
    origin = (-3.0 * sun).tolist()
    up = [0, 0, 1] if abs(sun[2]) < 0.9 else [1, 0, 0]
    return mi.load_dict({
        "type": "scene", "sky": {"type": "sunsky"},
        "integrator": {"type": "raycast", "accumulation_bits": bits, "compositing": compositing},
        "sensor": {"type": "perspective", "fov": 10,
                   "to_world": mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=up),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": 0.5,
                              "sigma_t": {"type": "gridvolume",
                                          "data": mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))}}}})


def test_a_sunsky_environment_bound_finds_the_sun_and_fixed_point_keeps_it():
    """A user renders a volume in front of Mitsuba's ``sunsky`` (the camera looking at the sun through a
    slab) with ``accumulation_bits=12, compositing='back_to_front'``. The environment's bound sizes the
    fixed-point buffer's integer bits (review43: the buffer starts from the environment behind the volume).
    For emitters other than constant and envmap the bound took the largest radiance over 64^2 uniform
    directions, which miss the sun's disc: 0.34 (the sky) where the sun has 21419, so the sun came out
    clipped at 2^0: the brightest pixel 0.346 where float gives 3970.7, silently. Now the bound also takes
    the directions the emitter's own sampling draws (stratified), which land on the sun: 21419, and the
    12-bit render's brightest pixel is 3971.2 (float 3970.7).

    Property: the bound is at least the brightest radiance found by 2^14 random importance samples of
    another seed (the sun's radiance is constant over its disc in Mitsuba 3.9.1's RGB sunsky, so both find
    the same value); the 12-bit image's brightest pixel is within 0.1 % of float's (the buffer's step is
    2^-12 of a unit whatever its integer bits, so a pixel near 4e3 rounds to far below 0.1 %; clipped, it
    was 0.01 % of float's)."""
    from rcq.renderer import environment_bound

    sky = mi.load_dict({"type": "scene", "sky": {"type": "sunsky"}})
    peak, sun = _sun(sky.environment())
    assert peak > 1e3, peak  # the sun, not the sky
    assert environment_bound(sky) >= peak * (1 - 1e-6), (environment_bound(sky), peak)
    ref = np.asarray(mi.render(_sun_scene(0, "back_to_front", sun), spp=1))
    fixed = np.asarray(mi.render(_sun_scene(12, "back_to_front", sun), spp=1))
    assert ref.max() > 100.0, ref.max()  # the sun is seen through the slab
    assert abs(fixed.max() - ref.max()) <= 1e-3 * ref.max(), (fixed.max(), ref.max())


def test_a_closed_stdout_pipe_does_not_fail_the_scene_load(tmp_path, monkeypatch, capfd):
    """``rcq render demo --variant llvm_ad_mono -D res=16 -o x.exr | true``: stdout is a pipe whose reader is
    gone. Where stdout is not a terminal the CLI logs Mitsuba's lines through a Python appender (review50:
    plain, not coloured); its print raised BrokenPipeError inside Mitsuba's logging of the film's
    "Monochrome mode enabled" warning, and the scene load failed: 'rcq: error: ... failed to instantiate film
    plugin of type "hdrfilm": ... BrokenPipeError', no image. Now the lost line is dropped and the image is
    written. (session 36: in this process, ``sys.stdout`` the write end of a pipe whose read end is closed, in
    place of a child process: the appender's print meets the same EPIPE; checked to fail so with the
    appender's ``except`` taken out: exit 2, "failed to instantiate film plugin ... [Errno 32] Broken pipe")"""
    import contextlib
    import os
    import sys

    from rcq import cli

    r, w = os.pipe()
    os.close(r)  # the reader is gone before anything is written
    pipe = os.fdopen(w, "w")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "stdout", pipe)
    out, variant = tmp_path / "x.exr", mi.variant()
    try:
        cli.main(["render", "demo", "--variant", "llvm_ad_mono", "-D", "res=16", "-o", str(out)])
    finally:
        monkeypatch.undo()
        with contextlib.suppress(OSError):
            pipe.close()
    err = capfd.readouterr().err
    assert "failed to instantiate" not in err and "BrokenPipeError" not in err and "Broken pipe" not in err, err
    assert out.is_file() and out.stat().st_size > 0, err
    assert mi.variant() == variant  # (the CLI leaves this process's variant as it was)

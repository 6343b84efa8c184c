"""review197: issue 19's error_target and every-gap skipping used on scenes written the way users write them.

The review rendered its own scenes (64x64, samples_per_voxel=0.5 so the step may grow to 2h, each against the
f = 64 render of the same options): a rotated, anisotropically scaled 40x32x24 grid inside a sphere, a turned cube
and an octahedron mesh; a CT-like int16 NRRD (air, soft tissue, lung, bone; spacing 0.9/1.1/2.5 mm, its own
origin) under ct-bone; an integer MHD with TF points at exact data values (300 and 301, plateaus at 300 and 700);
shells; a fog (opacity <= 0.003); near-opaque samples (0.995); a window TF and a linear TF with a 1e-4 step. At
targets of 4, 1 and 0.25 LSB in post, pre, Goss, pre-integrated, jitter, back to front and physical mode every
target held (at most 0.03 LSB; 0.0 where every ray sits at the h/64 clamp, as on the CT), and skipping changed no
bit of the shell scene. What failed: Phong in post, which the bound does not cover (the README said so, the
render did not: now a warning, and the miss an xfail below); fixed point, which warned below 16 bits, while 16
bits missed 1/255 by 2.6 LSB against the float image without a word (now the render warns where a ray's steps can
round by more than the target); and ``--raycast error_target=1/255``, as the README writes the target, was
refused as "must be a number" alone (now the refusal names the decimal). Measurements: BENCHMARKS.md, review197."""

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

LSB = 1.0 / 255.0
SMOOTH = "0 0 0 0 0; 0.15 0.1 0.2 0.6 0; 0.35 0.2 0.5 0.9 0.03; 0.6 1 0.6 0.2 0.2; 1 1 1 0.9 0.6"


def test_a_fraction_is_refused_with_its_decimal():
    """A user reads "error_target (e.g. 1/255 for one 8-bit LSB)" and types ``--raycast error_target=1/255``.
    Before: "'error_target' must be a number (got '1/255')", leaving the user to work out 0.00392157. Now the
    refusal says a fraction is not read (Mitsuba's XML <float> refuses "1/255" too: "could not parse floating
    point value") and gives the decimal to write. Not a fraction, or a fraction of an integer option, or over 0:
    the old message."""
    with pytest.raises(OptionError, match=r"'error_target' must be a number \(got '1/255': a fraction is not read.*"
                                          r"write 0\.00392157\)"):
        RaycastOptions(error_target="1/255")
    with pytest.raises(OptionError, match=r"write 0\.0156863\)"):  # 4/255, with blanks and a decimal point
        RaycastOptions(error_target=" 4. / 255 ")
    with pytest.raises(OptionError, match=r"'tf_alpha' must be a number \(got '-1/2'.*write -0\.5\)"):
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.4, tf_alpha="-1/2")
    for value in ("1/0", "abc", "1/2/3"):
        with pytest.raises(OptionError, match=r"'error_target' must be a number \(got '[^']*'\)$"):
            RaycastOptions(error_target=value)
    with pytest.raises(OptionError, match=r"'accumulation_bits' must be an integer \(got '24/2'\)$"):
        RaycastOptions(accumulation_bits="24/2")


def test_the_command_line_names_the_decimal(tmp_path):
    """``rcq render scene.xml --raycast error_target=1/255``: the flag's check (rcq.cli._check_raycast) says the
    decimal too, naming the flag, before anything is rendered."""
    from rcq.cli import _check_raycast

    with pytest.raises(OptionError, match=r"^--raycast error_target=1/255: 'error_target' must be a number .*"
                                          r"write 0\.00392157\)"):
        _check_raycast({"error_target": "1/255"}, {"error_target": "1/255"})


def test_render_help_names_issue_19s_options(capsys):
    """``rcq render --help``: its --raycast line named samples_per_voxel=8 alone ("see README"), so a user looking
    there for issue 19's options found neither. Now it names error_target with the decimal of one 8-bit LSB (the
    value the refusal above asks for) and skip_gaps."""
    import rcq.cli

    with pytest.raises(SystemExit):
        rcq.cli.build_parser().parse_args(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "error_target=0.00392157 (one 8-bit LSB, 1/255" in text and "skip_gaps=8" in text, text


def test_phong_in_post_with_an_error_target_warns():
    """error_target with shading='phong' in post: the bound (rcq.march.adaptive) covers the TF's colours and
    opacities, not the lighting's change inside a segment. Before: the README said so; the render said nothing,
    and a pixel missed the target (``test_phong_misses_on_grazing_rays``). Now the options warn, naming both; not
    in pre (the voxels are lit before the classified grid's bound is taken: covered), not unshaded, not at
    error_target=0."""
    with pytest.warns(UserWarning, match=r"error_target=0.00392157 bounds .* not of shading='phong''s lighting"):
        RaycastOptions(tf="linear", tf_points=SMOOTH, shading="phong", error_target=LSB)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        RaycastOptions(tf="linear", tf_points=SMOOTH, shading="phong", error_target=LSB, order="pre")
        RaycastOptions(tf="linear", tf_points=SMOOTH, error_target=LSB)
        RaycastOptions(tf="linear", tf_points=SMOOTH, shading="phong")


def _blobs(shape, k, seed, width):
    r = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n) for n in shape), indexing="ij")
    d = np.zeros(shape)
    for _ in range(k):
        c = r.uniform(0.25, 0.75, 3)
        d += r.uniform(0.4, 0.8) * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / width)
    return np.minimum(d, 1.0).astype(np.float32)  # clipped: plateaus of value 1, where the gradient is 0


def _mesh_scene(tmp_path, res=48):
    """The user's scene: a 40x32x24 grid (Z, Y, X = 24, 32, 40) of clipped blobs, placed by its own to_world
    (unit cube centred, scaled 1.7 x 1.1 x 0.8, turned 33 degrees about (1, 0.5, 0.2)), whose medium is bounded by
    an octahedron mesh that is not the grid's box; a perspective camera, a dim sky and a sun."""
    verts = np.array([[0.7, 0, 0], [-0.7, 0, 0], [0, 0.6, 0], [0, -0.6, 0], [0, 0, 0.65], [0, 0, -0.65]]) \
        + [0.05, 0.02, 0]
    faces = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    obj = tmp_path / "octa.obj"
    obj.write_text("".join(f"v {a:g} {b:g} {c:g}\n" for a, b, c in verts)
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    T = mi.ScalarTransform4f
    grid_to_world = T().rotate([1, 0.5, 0.2], 33) @ T().scale([1.7, 1.1, 0.8]) @ T().translate([-0.5, -0.5, -0.5])
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": SMOOTH},
        "sensor": {"type": "perspective", "fov": 20,
                   "to_world": T().look_at(origin=[2.2, 1.3, 3.0], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.05, 0.06, 0.1]}},
        "sun": {"type": "directional", "direction": [-0.4, -1, -0.6], "irradiance": {"type": "rgb",
                                                                                      "value": [1, 0.97, 0.9]}},
        "octa": {"type": "obj", "filename": str(obj), "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "sigma_t": {
                     "type": "gridvolume", "data": mi.TensorXf(_blobs((24, 32, 40), 7, 3, 0.08)[..., None]),
                     "to_world": grid_to_world}}},
    })


def _error(scene, **opts):
    """The largest error of the error_target render against f = 64, in LSB (the same options otherwise)."""
    r = scene.integrator().renderer
    r.count_samples = True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the warning above, tested there)
        r.set_options(**opts, samples_per_voxel=64.0, error_target=0.0)
        ref = np.array(render(scene, seed=1), np.float64)
        n_ref = float(dr.sum(r.last_steps)[0])
        r.set_options(**opts, samples_per_voxel=0.5, error_target=4 * LSB)
        img = np.array(render(scene, seed=1), np.float64)
    return float(np.abs(img - ref)[..., :3].max() / LSB), float(dr.sum(r.last_steps)[0]) / n_ref


PHONG = {"shading": "phong", "diffuse": 3.0, "ambient": 0.0, "specular": 0.0}


def test_the_mesh_scene_meets_the_target_unshaded(tmp_path):
    """The scene of the miss below, unshaded and in pre with the same lighting: 4 LSB met (measured 0.0059 and
    0.027 LSB, 10^3 and 10^2 below the target), the rays' steps not all at the h/64 clamp (0.89 and 0.87 of the
    f = 64 render's samples): what misses below is the lighting of post."""
    scene = _mesh_scene(tmp_path)
    err, share = _error(scene)
    assert err <= 4.0 and share < 0.95, (err, share)
    err, share = _error(scene, order="pre", **PHONG)
    assert err <= 4.0 and share < 0.95, (err, share)


@pytest.mark.xfail(strict=True, reason="review197: shading in post is not covered by error_target's bound "
                                       "(rcq.march.adaptive; README); the options warn. Measured 10.4 LSB at 4 LSB "
                                       "on a few grazing pixels, where f = 32 is 7.9 LSB from f = 64 as well")
def test_phong_misses_on_grazing_rays(tmp_path):
    """A user sets error_target=4/255 with shading='phong', diffuse=3 (ambient and specular 0) on the mesh scene.
    Measured: 10.36 LSB from f = 64 at 48x48 (4.2 at 32x32, 6.95 at 64x64: a few pixels along the octahedron's
    edge; the default diffuse=0.7, ambient 0.2, specular 0.3 gave 2.42, met). Ambient=3 alone (a colour scale)
    met it (0.018), so the lighting's change along the ray is what the bound misses."""
    err, _ = _error(_mesh_scene(tmp_path), **PHONG)
    assert err <= 4.0, err


def _shells(n=64, radii=(0.2, 0.55, 0.9)):
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    d = np.zeros_like(r)
    for rad in radii:  # shells 2.5 voxels thick, about 11 voxels of zeros between (at least one empty block)
        d = np.maximum(d, np.clip(1 - np.abs(r - rad) / 0.04, 0, 1))
    return d.astype(np.float32)


# slow tier (session 35): [options1] (pre) and [options4] (error_target), 0.9 and 0.7 s cold; the default run keeps
# every gap skipped bit for bit, fewer samples at 8 than 1 than off, in [options0] (post), [options2] (jitter) and
# [options3] (physical)
@pytest.mark.parametrize("options", [{}, pytest.param({"order": "pre"}, marks=pytest.mark.slow), {"jitter": True},
                                     {"tf": "none"}, pytest.param({"error_target": LSB, "samples_per_voxel": 0.5},
                                                                  marks=pytest.mark.slow)])
def test_every_gap_of_nested_shells_is_skipped_bit_for_bit(options):
    """Three nested spherical shells (64^3, a turned cube, a perspective camera: a ray through the middle crosses
    6 walls and 5 empty gaps). skip_gaps=8 and 1 against skipping off: the same bits (post, pre, jitter, physical,
    error_target), and 8 takes fewer samples than 1, which takes fewer than off (measured at 128^3 and 64x64:
    0.503, 0.515 of off), so the equality is of renders that skipped different gaps."""
    T = mi.ScalarTransform4f
    sensor = {"type": "perspective", "fov": 30,
              "to_world": T().look_at(origin=[2.2, 1.3, 3.0], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.05 0.2 0.4 0.9 0; 0.5 0.9 0.6 0.3 0.15; "
                                                            "1 1 1 1 0.4"}
    scene = mi.load_dict(grid_scene(_shells(), integrator=integ, to_world=T().rotate([0, 1, 0], 20),
                                    sensor=sensor, env=[0.05, 0.06, 0.1]))
    r = scene.integrator().renderer
    r.count_samples = True
    out = {}
    for label, skip, k in (("off", False, 1), ("1", True, 1), ("8", True, 8)):
        r.set_options(**options, empty_space_skipping=skip, skip_gaps=k)
        img = render(scene, seed=3)
        out[label] = (img.view(np.uint32), float(dr.sum(r.last_steps)[0]))
    assert np.array_equal(out["1"][0], out["off"][0]) and np.array_equal(out["8"][0], out["off"][0])
    assert out["8"][1] < out["1"][1] < out["off"][1], [v[1] for v in out.values()]


#: the user's TF with a jump: opacity 0.01 to 0.35 over 1e-4 of the range
JUMP = "0 0 0 0 0; 0.4 0.1 0.1 0.5 0.01; 0.4001 1 0.7 0.3 0.35; 1 1 1 1 0.4"


def _jump_scene():
    """48^3 clipped blobs in a cube turned 20 degrees about y, the TF with a jump, a perspective camera (48x48)."""
    T = mi.ScalarTransform4f
    sensor = {"type": "perspective", "fov": 30,
              "to_world": T().look_at(origin=[2.2, 1.3, 3.0], target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 48, "height": 48, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    return mi.load_dict(grid_scene(_blobs((48, 48, 48), 6, 5, 0.06), sensor=sensor, env=[0.05, 0.06, 0.1],
                                   integrator={"type": "raycast", "tf": "linear", "tf_points": JUMP},
                                   to_world=T().rotate([0, 1, 0], 20)))


def _fixed_point_shot(scene, bits, target):
    r = scene.integrator().renderer
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        r.set_options(accumulation_bits=bits, error_target=target, samples_per_voxel=0.5)
        img = np.array(render(scene, seed=1), np.float64)
    return img, [str(w.message) for w in said if "takes up to" in str(w.message)]


def test_error_target_with_16_bit_fixed_point_warns_where_rounding_can_miss_it():
    """A user renders the TF-with-a-jump scene at error_target=1/255 with accumulation_bits=16 (the README: "a
    warning below 16 bits"). Measured 2.59 LSB from the float image at f = 64 (2.64 at 64x64; samples_per_voxel=2
    at 16 bits: 18.9, a quadrature error), without a word. Now the render warns: a ray along the grid's diagonal
    takes up to 64 D / h = 5321 steps at h/64, each rounding by up to 2^-17, 0.0406 in all (10.4 LSB), and 20 bits
    keep it below 1 LSB; at 20 bits no warning, and the image is 0.132 LSB from the float one (met); at 20 bits a
    target of 0.25 LSB warns again (worst case 0.65 LSB; measured 0.13: met, the estimate is a worst case)."""
    scene = _jump_scene()
    r = scene.integrator().renderer
    r.set_options(samples_per_voxel=64.0, error_target=0.0, accumulation_bits=0)
    converged = np.array(render(scene, seed=1), np.float64)
    img, said = _fixed_point_shot(scene, 16, LSB)
    assert len(said) == 1 and "5321 steps" in said[0] and "accumulation_bits=20 keeps it below" in said[0], said
    assert np.abs(img - converged)[..., :3].max() > 2 * LSB  # the miss the warning is about
    img, said = _fixed_point_shot(scene, 20, LSB)
    assert said == [] and np.abs(img - converged)[..., :3].max() < 0.5 * LSB
    # (session 35: the 0.25 LSB target's warnings read from the warning's own function on the scene's grid, not
    # from two renders at its finest steps: the render above says the same function's words, as at 16 bits)
    from rcq.renderer import _warn_target_rounding

    grid = r.grid(scene)

    def said_at(bits, target):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _warn_target_rounding(grid, r.options.with_(accumulation_bits=bits, error_target=target))
        return [str(w.message) for w in caught if "takes up to" in str(w.message)]

    s16 = said_at(16, LSB)
    assert len(s16) == 1 and "5321 steps" in s16[0]  # (the function the render's warning came from)
    said = said_at(20, LSB / 4)
    assert len(said) == 1 and "accumulation_bits=22 keeps it below" in said[0], said
    assert said_at(24, LSB / 4) == [] and said_at(20, LSB) == []

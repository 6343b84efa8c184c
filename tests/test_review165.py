"""review165: a volume-rendering engineer's sweeps of a CT-like scene of their own (an oblique, anisotropic NRRD in a
sphere, a TF file, fog-thin, near-opaque and step TFs, 2 to 16 bits, f = 0.5 to 64).

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import types
import warnings

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import no_figures

T = mi.ScalarTransform4f


def _cube(alpha: float, **options):
    """A cube [-1, 1]^3 holding an 8^3 grid of 0.5 (h = 0.25), a TF of opacity ``alpha`` and colour 1 over [0, 1],
    seen head on by an orthographic camera (every pixel's ray crosses 8 voxels), no emitter (background 0)."""
    tf = f"0 1 1 1 {alpha!r}; 1 1 1 1 {alpha!r}"
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "tf": "linear", "tf_points": tf, "termination": 0.0, **options},
        "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])
                   @ T().scale([0.5, 0.5, 1]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous",
                              "sigma_t": {"type": "gridvolume",
                                          "grid": mi.VolumeGrid(np.full((8, 8, 8, 1), 0.5, np.float32)),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def _render_said(scene):
    """(the image's largest value, raycast's warnings of opacities rounded to 0)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        img = np.array(mi.render(scene, spp=1, seed=0))
    return float(img[..., :3].max()), [str(w.message) for w in caught if "rounds to 0" in str(w.message)
                                       or "stored as 0" in str(w.message)]


@pytest.mark.parametrize("bits, empty", [(2, True), (4, True), (5, False), (0, False)])
def test_a_step_tf_at_f_64_with_too_few_buffer_bits_is_said_to_vanish(bits, empty):
    """A user sweeps ``accumulation_bits=2,8,0`` over a step TF (opacity 0.8 per voxel length) at f = 64: the
    2-bit image was the background alone, the volume gone, without a word. Each sample's corrected opacity is
    a' = 1 - (1 - 0.8)^(1/64) = 0.02483, and a buffer of N bits rounding to nearest codes it
    floor(a' 2^N + 1/2): 0 for N = 2 (0.099), 4 (0.397), 1 for N = 5 (0.795). Now every render whose samples all
    code 0 warns, saying so and naming 5 bits; the image is exactly 0 there (no emitter), and at 5 bits (or
    float) it is not, and nothing is said."""
    opts = {"samples_per_voxel": 64.0, **({"accumulation_bits": bits} if bits else {})}
    top, said = _render_said(_cube(0.8, **opts))
    assert (top == 0.0) == empty, top
    if empty:
        assert len(said) == 1, said
        assert said[0].startswith(f"raycast: accumulation_bits={bits} (nearest): every opacity of the transfer "
                                  "function rounds to 0"), said
        assert "0.02483 a step at samples_per_voxel=64" in said[0] and "5 bits keep them all" in said[0], said
        assert "the volume adds nothing to the image" in said[0], said
    else:
        assert top > 0.1 and not said, (top, said)


@pytest.mark.parametrize("bits, empty", [(13, True), (14, False)])
def test_fog_thinner_than_a_truncating_buffers_lsb_is_said_lost(bits, empty):
    """The report's fog failure: fog of opacity 1e-4 per voxel at f = 1 (a' = 1e-4, the opacity as it is) in a
    truncating buffer: floor(1e-4 2^13) = 0 (0.82), floor(1e-4 2^14) = 1 (1.64), so 13 bits lose it and 14 keep
    it (``rcq bits --epsilon 1e-4 --samples-per-voxel 1``: 14 bits, truncate). Before, silently lost; now said,
    naming 14 bits."""
    top, said = _render_said(_cube(1e-4, samples_per_voxel=1.0, accumulation_bits=bits, rounding="truncate"))
    assert (top == 0.0) == empty, top
    if empty:
        assert len(said) == 1 and "(truncate)" in said[0] and "14 bits keep them all" in said[0], said
        assert "below the 13-bit buffer's LSB 0.0001221" in said[0], said
    else:
        assert top > 0.0 and not said, (top, said)


def test_one_control_point_lost_is_named_and_the_rest_drawn():
    """A CT TF whose soft tissue has opacity 0.003 per voxel and whose bone 0.9, at f = 2 with 8 buffer bits
    (nearest): the tissue's a' = 1 - 0.997^(1/2) = 0.001501, under half the LSB 2^-9 = 0.001953, is lost; the
    bone's 0.684 is not. The warning names the tissue's control point and 9 bits (0.001501 2^9 = 0.769 >= 1/2)."""
    from rcq.options import RaycastOptions
    from rcq.renderer import _warn_rounded_opacities

    class G:  # the one thing the warning reads of a grid
        voxel_length = 0.25

    opts = RaycastOptions(**{"tf": "linear", "tf_points": "0 1 0.5 0.4 0.003; 1 1 1 1 0.9",
                                     "samples_per_voxel": 2.0, "accumulation_bits": 8})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _warn_rounded_opacities(G(), opts)
    said = [str(w.message) for w in caught]
    assert len(said) == 1, said
    assert said[0].startswith("raycast: accumulation_bits=8 (nearest): transfer function control point 1 (value "
                              "0): opacity 0.003 rounds to 0 (0.001501 a step at samples_per_voxel=2"), said
    assert "9 bits keep it" in said[0] and "as if the TF had opacity 0 there" in said[0], said


@pytest.mark.parametrize("bits, encoding, empty", [(8, "linear", True), (12, "linear", True), (13, "linear", False),
                                                   (8, "sqrt", False)])
def test_fog_stored_in_too_few_bits_is_said_lost(bits, encoding, empty):
    """Pre-classified fog of opacity 1e-4 per voxel stored in M bits: round(1e-4 (2^M - 1)) is 0 for M = 8 (0.026)
    and 12 (0.41), 1 for 13 (0.82); with the square-root encoding at 8 bits round(0.01 x 255) = 3, stored as
    9 / 255^2 = 1.4e-4. Before, the image was 0 without a word; now the renders that store 0 warn, naming
    storage_bits=13 and the sqrt encoding's 9/255^2."""
    top, said = _render_said(_cube(1e-4, order="pre", samples_per_voxel=1.0, storage_bits=bits,
                                   alpha_encoding=encoding))
    assert (top == 0.0) == empty, top
    if empty:
        assert len(said) == 1 and said[0].startswith(f"raycast: storage_bits={bits} (linear): "), said
        assert "storage_bits=13 keeps them (alpha_encoding=sqrt in" in said[0], said
        assert "the classified grid holds no opacity" in said[0], said
    else:
        assert top > 0.0 and not said, (top, said)


class _Clock:
    """A render whose durations are given: ``render`` advances ``perf_counter`` by the next one."""

    def __init__(self, durations):
        self.now, self.left, self.calls = 0.0, list(durations), 0

    def perf_counter(self):
        return self.now

    def render(self, *args, **kwargs):
        self.now += self.left.pop(0)
        self.calls += 1
        return np.zeros((1, 1, 3), np.float32)


@pytest.mark.parametrize("durations, warm, calls", [
    ([1.323, 0.223, 0.021, 0.023, 0.022, 0.02], 0.023, 4),  # sw1's record: three warm, their median
    ([0.6, 0.25, 0.02, 0.02, 0.02, 0.02], 0.02, 4),  # one held-up render of 0.25 s, then three of 0.02
    ([2.0, 1.2, 1.1], 1.2, 2),  # a render of a second or more: one warm render, as before
    ([2.0, 0.5, 9.0], 0.5, 2),  # one of a third of a second or more: one (review32's case)
    ([0.5, 0.3, 0.31, 0.29, 0.3], 0.3, 4),  # 0.3 s renders: three warm (0.9 s)
])
def test_one_held_up_warm_render_is_not_the_records_time(monkeypatch, durations, warm, calls):
    """A user sweeps ``samples_per_voxel`` x ``order`` on a loaded machine: 2 of its 15 records (preintegrated at
    f = 0.5 and 2) said 0.223 s and 0.200 s where a rerun said 0.024 s and 0.041 s, 10 times their neighbours on
    ``sweep_speed_vs_error.png``. Their one warm render had been held up past the 0.2 s that ended the timing,
    and the median of one render is that render. Now at least 3 warm renders are timed where the first took under
    1/3 s: a held-up first one of 0.223 s (or 0.25 s) among renders of 0.02 s gives 0.023 (0.02); a first warm
    render of 1/3 s or more is still the one (the record's cost unchanged: two renders would give their mean);
    renders of 0.3 s get three (0.9 s, one before). The durations are a fake clock's: the first is the compiling
    render, the rest warm ones."""
    from rcq.analysis import sweep

    clock = _Clock(durations)
    monkeypatch.setattr(sweep, "render", clock.render)
    monkeypatch.setattr(sweep, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    _, first, got = sweep._render_twice(None, 1, 0)
    assert first == pytest.approx(durations[0]) and got == pytest.approx(warm), (first, got)
    assert clock.calls == calls, clock.calls


def test_a_swept_tf_that_the_reference_does_not_set_is_said(tmp_path, capsys, monkeypatch):
    """A user sweeps four TF files over f with ``--reference samples_per_voxel=64``: the one reference renders the
    scene's own TF, so the fog, near-opaque and step TFs' RMSE "vs reference" was 0.339, 0.251 and 0.115 at every
    f from 0.5 to 8 (the distance between two pictures), charted as their speed against error, without a word.
    Now a swept option that changes what is drawn (here the window's ``tf_hi``) and that ``--reference`` does not
    set is warned of, naming it and the two ways out; with ``--reference tf_hi=...`` it is not."""
    from rcq import cli

    base = ["sweep", "iso", "--param", "samples_per_voxel=1,2", "--param", "tf_hi=50.5,51.5", "-D", "res=8",
            "--reference", "samples_per_voxel=8", "-q"]
    no_figures(monkeypatch)
    capsys.readouterr()
    assert cli.main(base + ["-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert ("sweep: --param tf_hi=50.5,51.5 changes what is drawn, and --reference does not set 'tf_hi': the one "
            "reference renders the scene's own tf_hi") in err, err
    assert "--reference tf_hi=VALUE" in err, err
    assert cli.main(base + ["--reference", "tf_hi=51.5", "-o", str(tmp_path / "b")]) == 0
    assert "changes what is drawn" not in capsys.readouterr().err


@pytest.mark.parametrize("notes, line", [({"description": "soft tissue faint, bone white"},
                                          "preset tf.json: soft tissue faint, bone white -->"),
                                         ({}, "preset tf.json -->")])
def test_rcq_scene_names_a_tf_files_description_in_its_comment(tmp_path, monkeypatch, notes, line):
    """A user writes their TF as a bare JSON TF file (``{"type": "linear", "description": ..., "points": ...}``,
    the README's form; ``description`` is kept as a note) and runs ``rcq scene ct.nrrd -o mine/ct.xml --preset
    tf.json``. Before: the XML's comment said ``preset tf.json:  -->`` (the preset's empty source, its description
    dropped). Now it gives the description, and a file with neither says ``preset tf.json`` alone."""
    import json

    from rcq import cli

    monkeypatch.chdir(tmp_path)
    v = np.full((6, 5, 4), -1000.0, np.float32)
    v[1:5, 1:4, 1:3] = 400.0
    np.save("ct.npy", v)
    (tmp_path / "tf.json").write_text(json.dumps({"type": "linear", **notes,
                                                  "points": [[-1000, 0, 0, 0, 0], [400, 1, 1, 1, 0.5]]}))
    assert cli.main(["scene", "ct.npy", "-o", "mine/ct.xml", "--preset", "tf.json"]) == 0
    head = (tmp_path / "mine" / "ct.xml").read_text().splitlines()[1].strip()
    assert head == line.removesuffix(" -->"), head  # (since review195 the scan's placement is said on the next line)


def test_an_error_target_of_no_effect_at_f_64_is_said_why(tmp_path, capsys):
    """A user sweeps ``--param error_target=0,0.004`` with the scene's f at 64 (``-D f=64``): the target's steps
    lie between h/64 and h/f, here h/64 alone, so both images are the uniform f = 64's, bit for bit. The note said
    "it has no effect on this scene's renders (an option the integrator does not use in this mode, ...)", which
    it does use; now it says why (every target takes h/64) and to sweep it at samples_per_voxel=0.5."""
    from rcq import cli

    capsys.readouterr()
    assert cli.main(["sweep", "iso", "--param", "error_target=0,0.004", "-D", "f=64", "-D", "res=8", "-q",
                     "-o", str(tmp_path / "sw")]) == 0
    said = capsys.readouterr()
    text = said.out + said.err
    assert "note: --param error_target: its 2 values gave the same image, bit for bit" in text, text
    assert "at samples_per_voxel=64 (or where its bound asks for h/64 everywhere) every target takes h/64" in text
    assert "an option the integrator does not use" not in text, text


def _march_kernels(scene, renders: int = 3):
    """The hash of the widest kernel of each of ``renders`` renders (one ray a pixel: the march), and the images."""
    import drjit as dr

    hashes, images = [], []
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for _ in range(renders):
            dr.kernel_history()  # (clears it)
            images.append(np.array(mi.render(scene, spp=1, seed=0)))
            ks = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT and k.get("size") == 35]
            hashes.append(max(ks, key=lambda k: k.get("operation_count", 0))["hash"])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return hashes, images


@pytest.mark.parametrize("order", ["preintegrated", "pre"])
def test_the_render_that_builds_a_table_compiles_the_march_kernel_of_the_later_renders(order):
    """A user sweeps ``samples_per_voxel`` x ``order=post,preintegrated``: the first preintegrated setting's warm
    time was 0.40 to 0.50 s for renders of 0.03 s (three sweeps of three TFs). The render that built a
    pre-integration table (inside the trace of Mitsuba's render, its ``dr.eval`` evaluating the trace's scheduled
    variables too) compiled a march kernel that the later renders did not use: the second render compiled another
    (0.85 to 0.95 s measured), and the sweep timed that compile as the warm render. Now the tables are built before
    the trace: the first render's march kernel is the later ones' (one compile), and the images are the same bit for
    bit. (``pre``, whose classified grid is built there too, had one kernel before as after.)"""
    scene = _cube(0.3, order=order, samples_per_voxel=0.5, **({"preintegration_table": 64}
                                                              if order == "preintegrated" else {}))
    film = scene.sensors()[0].film()
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith(".size") and "film" in k)
    params[key] = [7, 5]
    params.update()
    assert list(film.size()) == [7, 5]
    hashes, images = _march_kernels(scene)
    assert hashes[0] == hashes[1] == hashes[2], hashes
    assert all(np.array_equal(images[0], im) for im in images[1:])
    assert float(images[0][..., :3].max()) > 0.1


def test_speed_against_error_names_a_long_parameters_points_by_value(tmp_path):
    """A user sweeps ``--param samples_per_voxel=...`` x ``--param order=post,preintegrated`` with a reference:
    each point of ``sweep_speed_vs_error.png`` was named ``samples_per_voxel=1`` (19 characters), and the names of
    neighbouring curves' points overlapped. Now a parameter name longer than 4 characters is said once, in the
    title ("each point named by its samples_per_voxel"), and the points by value ("1", "2 (= reference)"); a short
    one (``f``) keeps ``f=1`` beside each point (review104's test)."""
    import matplotlib.pyplot as plt

    from rcq.analysis import plots
    from rcq.analysis.sweep import SweepResult

    recs = [{"config": {"samples_per_voxel": v, "order": o}, "seconds": t, "rmse_vs_reference": e,
             "rmse_vs_reference_medium": e}
            for v, o, t, e in (("1", "post", 0.02, 0.01), ("2", "post", 0.03, 0.0), ("1", "preintegrated", 0.02, 0.02),
                               ("2", "preintegrated", 0.04, 0.005))]
    result = SweepResult(params=[("samples_per_voxel", ["1", "2"]), ("order", ["post", "preintegrated"])],
                         records=recs, reference={"samples_per_voxel": "2"})
    kept, real_close = {}, plt.close
    plt.close = lambda fig=None: kept.setdefault("fig", fig)
    try:
        plots.sweep_speed_vs_error_plot(result, str(tmp_path / "s.png"))
    finally:
        plt.close = real_close
    ax = kept["fig"].axes[0]
    assert sorted(t.get_text() for t in ax.texts) == ["1", "1", "2", "2 (= reference)"]
    assert ax.get_title() == "each point named by its samples_per_voxel"
    assert plots.overflowing_text(kept["fig"]) == []
    real_close(kept["fig"])

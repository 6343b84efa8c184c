"""Readiness for ``cuda_ad_rgb`` and Python scripting through Mitsuba's API (review 35). Each test's
docstring says what the user did, what happened before and what happens now; all run on ``llvm_ad_rgb``."""

from __future__ import annotations

import re

import numpy as np
import pytest

import rcq
import rcq.scenes


@pytest.fixture(autouse=True)
def _llvm():
    rcq.set_variant("llvm_ad_rgb")


def _gridvolumes(text: str) -> list[str]:
    return re.findall(r'<volume type="gridvolume".*?</volume>', text, flags=re.S)


def test_bundled_and_scan_scenes_read_their_grid_in_float32_on_cuda(tmp_path):
    """``rcq render absorb --variant cuda_ad_rgb`` (or ``rcq compare absorb``, volpath as the reference).

    Before: the bundled XMLs and the scenes ``rcq scene`` writes for scans left ``accel`` out, and Mitsuba's
    gridvolume defaults to ``accel=true``: on CUDA volpath (the reference) read the grid through the
    texture unit, whose trilinear weights have 8 fractional bits, while rcq's lookup is float32.
    Now: each gridvolume says ``<boolean name="accel" value="false"/>``. On LLVM ``accel`` has no effect:
    measured on the eight scenes at 24x24 (raycast, and volpath on absorb and scatter), every image before
    the change equals the one after bit for bit; here absorb's raycast and volpath images with
    ``accel`` true and false are equal."""
    import os

    import mitsuba as mi

    from rcq.scan import scene as scan_scene

    for name in rcq.scenes.names():  # the XMLs as installed (their grids are not needed)
        text = open(os.path.join(os.path.dirname(rcq.scenes.__file__), name)).read()
        vols = _gridvolumes(text)
        assert vols and all('<boolean name="accel" value="false"/>' in v for v in vols), name
    # the scan writer (``rcq scene``): a scene of a small NIfTI scan
    import nibabel as nib

    from rcq.io.readers import read_scan
    from rcq.io.scene import load_scene
    from rcq.optics.transfer import LinearTF

    nii = str(tmp_path / "scan.nii.gz")
    nib.save(nib.Nifti1Image(np.arange(6 * 5 * 4, dtype=np.int16).reshape(6, 5, 4), np.eye(4)), nii)
    xml = str(tmp_path / "scan.xml")
    scan_scene.write_scene(read_scan(nii), xml, LinearTF([[0, 1, 1, 1, 0], [120, 1, 1, 1, 1]]),
                           scan_scene.SceneSettings(res=8))
    vols = _gridvolumes(open(xml).read())
    assert len(vols) == 1 and '<boolean name="accel" value="false"/>' in vols[0]
    assert load_scene(xml).shapes()[0].interior_medium() is not None

    path = rcq.scenes.path("absorb.xml", out_dir=str(tmp_path))
    text = open(path).read()
    accel = tmp_path / "absorb_accel.xml"
    accel.write_text(text.replace('<boolean name="accel" value="false"/>', '<boolean name="accel" value="true"/>'))
    images = []
    for p in (path, str(accel)):
        sc = mi.load_file(p, res="16")
        vp = mi.load_dict({"type": "volpath", "max_depth": 2})
        images.append((np.array(mi.render(sc, spp=1)), np.array(mi.render(sc, integrator=vp, spp=2))))
    assert np.array_equal(images[0][0], images[1][0]) and np.array_equal(images[0][1], images[1][1])
    assert images[0][0].mean() > 0.1


def test_grid_check_admits_the_cuda_texture_units_weights():
    """A user's own XML (no ``accel``: Mitsuba's default true) loaded with ``cuda_ad_rgb``: rcq checks its
    reconstruction of the grid against Mitsuba's own lookup at random points.

    Before: the tolerance was 2e-3 of the largest value on every backend; the texture unit's 8-bit weights
    put Mitsuba's lookup up to 3 * 2^-8 of the data's range off the float32 interpolant, so a sharp grid
    would have been refused ("disagrees with Mitsuba's own gridvolume ... please report this scene").
    Measured here on a random 0/1 grid 16^3 with the weights rounded down to 1/256: max |difference| 6.0e-3
    against the LLVM tolerance 2e-3. Now: on ``cuda_*`` variants the tolerance adds 3 * 2^-8 of the range
    (13.7e-3 for this grid); on LLVM it is unchanged."""
    from rcq.volume import grid as gridmod

    rng = np.random.default_rng(3)
    data = (rng.uniform(size=(16, 16, 16)) > 0.5).astype(np.float32)
    u = rng.uniform(0.05, 0.95, size=(4000, 3))
    n = 16
    g = u * n - 0.5
    i0 = np.floor(g).astype(np.int64)
    a = np.floor((g - i0) * 256) / 256  # the texture unit's 8 fractional bits (worst case: truncated)
    hw = np.zeros(len(u))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = ((a[:, 0] if dx else 1 - a[:, 0]) * (a[:, 1] if dy else 1 - a[:, 1])
                     * (a[:, 2] if dz else 1 - a[:, 2]))
                hw += w * data[np.minimum(i0[:, 2] + dz, n - 1), np.minimum(i0[:, 1] + dy, n - 1),
                               np.minimum(i0[:, 0] + dx, n - 1)]
    err = float(np.abs(hw - gridmod.trilinear_ref(data, u)).max())
    llvm, cuda = (gridmod._check_tolerance(data, 1.0, v) for v in ("llvm_ad_rgb", "cuda_ad_rgb"))
    assert llvm == pytest.approx(2e-3 + 1e-6)
    assert llvm < err <= cuda, (llvm, err, cuda)
    assert gridmod._check_tolerance(data, 2.0, "cuda_ad_rgb") == pytest.approx(2 * cuda, rel=1e-3)


def test_threads_and_workers_say_what_they_mean_on_cuda(monkeypatch, capsys):
    """``rcq render scan.nii.gz --variant cuda_ad_rgb -t 8 ...`` and ``rcq sweep ... --variant cuda_ad_rgb
    --workers 4``. Before: both silent; -t set Dr.Jit's CPU thread count, which no CUDA kernel uses, and
    --workers started 4 processes that all render on the one GPU, each with its own scene copy in its
    memory. Now: ``rcq: warning: -t 8 has no effect on cuda_ad_rgb: ...`` and a warning that the 4
    worker processes share the GPU (one process avoids that; one worker per GPU with --scheduler); on
    LLVM neither says anything. (Checked here with the variant faked: no GPU.)"""
    import argparse

    import drjit as dr
    import mitsuba as mi

    from rcq import cli
    from rcq.analysis import distribute

    n = dr.thread_count()
    monkeypatch.setattr(rcq, "set_variant", lambda v: None)
    try:
        for variant, warned in (("cuda_ad_rgb", True), ("llvm_ad_rgb", False)):
            monkeypatch.setattr(mi, "variant", lambda v=variant: v)
            cli._start(argparse.Namespace(variant=variant, threads=2, quiet=True))
            err = capsys.readouterr().err
            assert ("rcq: warning: -t 2 has no effect on cuda_ad_rgb" in err) == warned, err
    finally:
        monkeypatch.undo()
        dr.set_thread_count(n)
    note = distribute.gpu_workers_note("cuda_ad_rgb", 4)
    assert "--workers 4 on cuda_ad_rgb" in note and "share" in note and "--scheduler" in note
    assert distribute.gpu_workers_note("llvm_ad_rgb", 4) is None
    assert distribute.gpu_workers_note("cuda_ad_rgb", 1) is None

    # executor(): the note as a warning, before any cluster starts (the cluster refused here to stop early)
    import distributed

    class Refused(Exception):
        pass

    def refuse(*a, **k):
        raise Refused

    monkeypatch.setattr(mi, "variant", lambda: "cuda_ad_rgb")
    monkeypatch.setattr(distributed, "LocalCluster", refuse)
    # a cluster that cannot start is said in one line, nothing written (review68), the cause named
    from rcq.errors import RcqError

    with pytest.warns(UserWarning, match="worker processes share this machine's GPU"), \
            pytest.raises(RcqError, match=r"did not start \(Refused\)"):
        with distribute.executor(workers=3):
            pass


def test_packing_benchmark_takes_the_variant(tmp_path, monkeypatch, capsys):
    """``python benchmarks/packing.py --variant cuda_ad_rgb`` (a GPU's layouts). Before: no ``--variant``
    (``unrecognized arguments``, exit 2); the script set ``llvm_ad_rgb`` itself and built its float16
    packets from ``dr.llvm.ad`` whatever the variant. Now: ``--variant`` as the other benchmarks take it
    (default llvm_ad_rgb), the packet types taken from the variant's own module, the variant in the JSON;
    here a tiny llvm_ad_rgb run (16^3, 8x8, 2.6 s) and, without a GPU, cuda_ad_rgb refused with rcq's
    message that it needs an NVIDIA GPU. (Since session 35 the script's ``main`` in this process, whose variant
    is llvm_ad_rgb already: its argument parsing and run are the same; the refusal comes before any variant
    is set.)"""
    import json
    import os

    bench = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
    monkeypatch.syspath_prepend(bench)
    import packing

    from rcq import backend
    from rcq.errors import RcqError

    base = ["--n", "16", "--res", "8", "--steps", "4", "--rounds", "1",
            "--march-res", "0", "--only", "f32 x8,f16 pair A2h,f16 quad A4h"]
    out = tmp_path / "p.json"
    capsys.readouterr()
    import drjit as dr

    history = dr.flag(dr.JitFlag.KernelHistory)
    try:
        assert packing.main([*base, "--variant", "llvm_ad_rgb", "--json", str(out)]) == 0
    finally:  # (the script turns Dr.Jit's kernel history on for its timings: off again for the tests after)
        dr.set_flag(dr.JitFlag.KernelHistory, history)
        dr.kernel_history()
    stdout = capsys.readouterr().out
    assert "f16 quad A4h   equal to today's float16: True" in stdout, stdout
    assert json.loads(out.read_text())["variant"] == "llvm_ad_rgb"
    if not backend.cuda_available():
        with pytest.raises(RcqError, match="NVIDIA GPU"):
            packing.main([*base, "--variant", "cuda_ad_rgb"])
        import mitsuba as mi

        assert mi.variant() == "llvm_ad_rgb"


def _ortho_scene(integrator, pixel_format="rgba", env=None, spp=64):
    """A 16 x 16 orthographic view twice as wide as a grid cube (its corners miss the volume), no
    environment emitter unless ``env``: tests/test_review19.py's scene."""
    from tests.test_review19 import _no_sky_scene

    return _no_sky_scene(integrator, pixel_format=pixel_format, env=env, spp=spp)


def test_exact_reference_renders_an_orthographic_camera(monkeypatch):
    """``mi.render(scene, integrator=mi.load_dict({"type": "rcq_exact"}))`` with an ``orthographic``
    sensor, 16 x 16 at 64 spp (16384 rays, an 8^3 grid). Before: ``ValueError: operands could not be
    broadcast together with shapes (6302,8) (0,1)``: the rays share one direction, which Dr.Jit keeps as
    one value, and the integration in chunks of rays (10082 rays here) sliced that one row away beyond
    the first chunk (below one chunk it broadcast by luck). Now the rays' origins and directions are
    broadcast to one row each first: the image is the one integrated in a single chunk, bit for bit, and
    agrees with raycast at f = 64 (max |diff| 6e-8, sky 1)."""
    import mitsuba as mi

    import rcq.march.exact as exact

    img = np.array(mi.render(_ortho_scene({"type": "rcq_exact"}, pixel_format="rgb", env=[1, 1, 1]), seed=0))
    monkeypatch.setattr(exact, "_CHUNK_POINTS", 1 << 30)
    whole = np.array(mi.render(_ortho_scene({"type": "rcq_exact"}, pixel_format="rgb", env=[1, 1, 1]), seed=0))
    assert np.array_equal(img, whole) and img.min() < 0.9
    rc = np.array(mi.render(_ortho_scene({"type": "raycast", "samples_per_voxel": 64.0}, pixel_format="rgb",
                                         env=[1, 1, 1]), seed=0))
    assert np.abs(rc - img).max() < 1e-5, np.abs(rc - img).max()


def test_exact_reference_alpha_is_the_volumes_coverage():
    """``rcq_exact`` on a film with ``pixel_format="rgba"`` and no environment emitter (a volume to lay
    over a background of one's own; 16 x 16 orthographic, corners outside the grid's cube, 64 spp).
    Before: A was 1 in every pixel (the mask of every sample), where raycast's and volpath's A is 0 where
    the rays miss the volume (A's mean 1.0 against raycast's 0.2501 and volpath's 0.2498). Now rcq_exact
    takes raycast's rule (volpath's): 1 with an environment seen, else a sample counts with the opacity
    1 - T as probability: A's mean 0.2501, 0 in the corners, 1 everywhere with a sky, drawn again with the
    sky hidden (``hide_emitters``); R, G, B are the rgb film's bit for bit."""
    import mitsuba as mi

    img = np.array(mi.render(_ortho_scene({"type": "rcq_exact"}), seed=0))
    alpha = img[..., 3]
    assert alpha[0, 0] == 0.0 and alpha[-1, -1] == 0.0 and alpha.max() > 0.3
    rc = np.array(mi.render(_ortho_scene({"type": "raycast", "opacity_aov": True}), seed=0))
    assert abs(alpha.mean() - rc[..., 4].mean()) < 0.01 and abs(alpha.mean() - rc[..., 3].mean()) < 0.01
    rgb = np.array(mi.render(_ortho_scene({"type": "rcq_exact"}, pixel_format="rgb"), seed=0))
    assert np.array_equal(img[..., :3], rgb)
    sky = np.array(mi.render(_ortho_scene({"type": "rcq_exact"}, env=[1, 1, 1]), seed=0))
    assert np.all(sky[..., 3] == 1.0)
    hidden = np.array(mi.render(_ortho_scene({"type": "rcq_exact", "hide_emitters": True}, env=[1, 1, 1]),
                                seed=0))
    assert hidden[0, 0, 3] == 0.0 and abs(hidden[..., 3].mean() - alpha.mean()) < 0.01


@pytest.mark.parametrize("key", ["sensor.to_world", "env.radiance.value"])
def test_a_gradient_raycast_does_not_take_is_refused_at_mi_render(key, monkeypatch):
    """``params = mi.traverse(scene); dr.enable_grad(params["sensor.to_world"]); params.update();
    img = mi.render(scene, params); dr.backward(loss(img))`` (a camera pose fit, or an emitter's
    radiance) with raycast. Before: the whole forward render ran (its march traced every ray), and
    only ``dr.backward`` said "gradients are enabled on 'sensor.to_world', which raycast does not
    differentiate". Now ``mi.render(scene, params)`` refuses it before any ray is traced (the march is
    not entered: 0 calls of the renderer's sample), the same OptionError as the cause of Dr.Jit's
    custom-op RuntimeError; ``mi.render(scene)`` without the parameters (no derivative asked) still
    renders, and ``render_forward``/``render_backward`` refuse as before."""
    import drjit as dr
    import mitsuba as mi

    from rcq.errors import OptionError
    from tests.conftest import grid_scene

    rng = np.random.default_rng(7)
    scene = mi.load_dict(grid_scene(rng.random((8, 8, 8)), integrator={"type": "raycast"}, env=[1, 1, 1],
                                    res=(16, 16)))
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    renderer = scene.integrator().renderer
    calls = []
    sample = renderer.sample
    monkeypatch.setattr(renderer, "sample", lambda *a, **k: calls.append(1) or sample(*a, **k))
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, params, seed=0)
    cause = info.value
    while cause.__cause__ is not None or cause.__context__ is not None:
        cause = cause.__cause__ or cause.__context__
    assert isinstance(cause, OptionError) and f"gradients are enabled on '{key}'" in str(cause), cause
    assert calls == []
    img = np.array(mi.render(scene, seed=0))  # no derivative asked: rendered
    assert calls and img.min() < 0.9
    with pytest.raises(OptionError, match=f"gradients are enabled on '{key}'"):
        scene.integrator().render_backward(scene, params, dr.ones(mi.TensorXf, (16, 16, 3)))


@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_lookup_from_device_values_is_the_host_ones(wrap):
    """The float32 lookup made from the scene's own device array (``device=``: a gather through the
    padding's index map) holds the same words as the one made from the host copy (``np.pad`` and an
    upload), bit for bit, bricked or row by row; other formats ignore ``device`` (encoded on the host)."""
    import mitsuba as mi

    from rcq.volume.lookup import DataLookup
    from rcq.volume.packed import PackedLookup

    rng = np.random.default_rng(2)
    data = (rng.random((7, 10, 13)) * 4).astype(np.float32)
    dev = mi.Float(data.ravel())
    for kind in (PackedLookup, DataLookup):
        for fmt in ("float32", "float16", "uint8"):
            host = kind(data, fmt, wrap=wrap)
            here = kind(data, fmt, wrap=wrap, device=dev)
            assert np.array_equal(np.array(host.array), np.array(here.array)), (kind, fmt)
            assert here.res == host.res and here.strides == host.strides


def test_a_density_fit_step_pads_its_grid_on_the_device(monkeypatch):
    """A density fit (``params[key] = new grid; params.update(); mi.render(scene, params)``, each
    step a new ``sigma_t.data``). Before: every step read the tensor back to the host, padded it there
    (``np.pad``) and copied the padded grid to the device again: on CUDA a device-to-host-to-device
    round trip per step; on LLVM at 160^3 the host part of the rebinding took 71 ms of a 0.77 s step
    (64^2, profile). Now the lookup is gathered from the tensor on the device (no ``np.pad``, nothing
    uploaded; 56 ms of the rebinding left here, mostly the host copy that the NaN check, the skip
    blocks and the float64 twins read); images bit for bit the host path's, gradients to float32
    rounding (see below)."""
    import drjit as dr
    import mitsuba as mi

    from rcq.volume import grid as gridmod
    from tests.conftest import grid_scene

    rng = np.random.default_rng(4)
    start = (rng.random((12, 12, 12)) * 2).astype(np.float32)
    steps = [(rng.random((12, 12, 12)) * 2).astype(np.float32) for _ in range(2)]

    real_pad = np.pad

    def pad(a, *args, **kw):  # the grid's values padded on the host (the gradient's index map may be)
        assert not np.issubdtype(np.asarray(a).dtype, np.floating), "np.pad of the grid's values"
        return real_pad(a, *args, **kw)

    def run(device_path: bool):
        if not device_path:
            monkeypatch.setattr(gridmod, "_device_values", lambda t: None)
        scene = mi.load_dict(grid_scene(start, integrator={"type": "raycast"}, env=[1, 1, 1], res=(16, 16)))
        params = mi.traverse(scene)
        key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
        mi.render(scene, seed=0)  # the first load (its padding index made and kept)
        out = []
        for new in steps:
            params[key] = mi.TensorXf(new[..., None])
            dr.enable_grad(params[key])
            params.update()
            if device_path:
                with monkeypatch.context() as m:
                    m.setattr(np, "pad", pad)
                    img = mi.render(scene, params, seed=0)
                    dr.backward(dr.mean(img))
            else:
                img = mi.render(scene, params, seed=0)
                dr.backward(dr.mean(img))
            out.append((np.array(img), np.array(dr.grad(params[key]))))
        monkeypatch.undo()
        return out

    now, before = run(True), run(False)
    for (a, ga), (b, gb) in zip(now, before, strict=True):
        # the image bit for bit; the gradients to float32 rounding: they differed in 3 of about 12 runs of
        # this test under load (not in 20 repeated script runs of either path, which agree bit for bit):
        # taken for the backward's scatter-adds summing in the order the threads reach them
        assert np.array_equal(a, b)
        assert np.abs(ga - gb).max() <= 1e-5 * np.abs(gb).max(), (np.abs(ga - gb).max(), np.abs(gb).max())
        assert np.abs(ga).max() > 0


def test_a_plugin_that_fails_to_load_is_not_blamed_on_libllvm_or_the_gpu(monkeypatch):
    """``rcq.set_variant("cuda_ad_rgb")`` (or any variant) where importing a plugin for it fails after
    Mitsuba switched (a module-level error, a missing dependency: here a variant callback raising
    ``ImportError: boom``). Before: "could not start variant 'llvm_ad_mono': boom. Dr.Jit's CPU
    backend needs libLLVM 17 or newer ... apt-get install libllvm19", and on CUDA "needs an NVIDIA GPU
    and its CUDA driver" on a machine that has both. Now: "variant 'llvm_ad_mono' started, but loading
    the plugins for it failed: ImportError: boom (not a problem of the libLLVM; RCQ_DEBUG=1 shows
    where)", the cause chained."""
    import mitsuba as mi

    from rcq import backend
    from rcq.errors import BackendError

    def boom(old, new):
        raise ImportError("boom")

    mi.detail.add_variant_callback(boom)
    try:
        with pytest.raises(BackendError) as info:
            rcq.set_variant("llvm_ad_mono")
    finally:
        mi.detail.remove_variant_callback(boom)
    msg = str(info.value)
    assert "started, but loading the plugins for it failed: ImportError: boom" in msg, msg
    assert "apt-get" not in msg and isinstance(info.value.__cause__, ImportError)
    # the CUDA branch: a GPU found, the variant switched, a plugin failing (simulated: no GPU here)
    monkeypatch.setattr(backend, "cuda_available", lambda: True)
    state = {"variant": mi.variant()}

    def switch(v):
        state["variant"] = v
        raise ImportError("boom")

    monkeypatch.setattr(mi, "set_variant", switch)
    monkeypatch.setattr(mi, "variant", lambda: state["variant"])
    with pytest.raises(BackendError) as info:
        backend.set_variant("cuda_ad_rgb")
    assert "not a problem of the GPU" in str(info.value) and "NVIDIA GPU" not in str(info.value)
    monkeypatch.undo()
    rcq.set_variant("llvm_ad_rgb")


@pytest.mark.parametrize("example", ["fit_tf.py", "density_tomography.py"])
def test_examples_take_the_variant_from_the_environment(example, tmp_path):
    """``RCQ_VARIANT=cuda_ad_rgb python examples/fit_tf.py`` (as ``rcq`` takes ``$RCQ_VARIANT``).
    Before: the examples set ``llvm_ad_rgb`` themselves and ran on the CPU whatever the environment
    said. Now they call ``rcq.set_variant()``: ``$RCQ_VARIANT``, else llvm_ad_rgb; here, without a GPU,
    the CUDA variant is refused with rcq's message before any work (``--iterations 0`` would have been
    the argument error otherwise)."""
    import os
    import subprocess
    import sys

    from rcq import backend

    if backend.cuda_available():
        pytest.skip("a CUDA device is present")
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "examples", example)
    r = subprocess.run([sys.executable, script, "--iterations", "0"], cwd=tmp_path, capture_output=True,
                       text=True, timeout=300, env={**os.environ, "RCQ_VARIANT": "cuda_ad_rgb"})
    assert r.returncode != 0 and "NVIDIA GPU" in r.stderr and "RCQ_VARIANT" in r.stderr, r.stderr[-1500:]


def test_device_check_reports_whether_rcq_reads_an_accel_true_scene():
    """``python benchmarks/device_check.py`` (the prepared GPU check), section "gridvolume accel". Before:
    it printed how far Mitsuba's accel=true lookup is from accel=false, not whether rcq can read a user's
    scene that leaves accel at true on that device (its check against Mitsuba's lookup, its placement
    through Mitsuba's AD). Now it also loads a rotated sharp 0/1 grid with accel true and false through
    rcq.volume.grid.find_grid and reports whether both load and how far the placements differ; on LLVM
    both load, placements equal (0.0), trilinear/clamp found alone."""
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
    try:
        import device_check
        from common import sphere_density
    finally:
        sys.path.pop(0)
    r = device_check._gridvolume_accel("llvm_ad_rgb", sphere_density(16))
    assert r["max_abs_accel_vs_not"] == 0.0 and r["rcq_reads_accel_true_scene"] is True, r
    assert r["to_local_max_diff_accel_vs_not"] == 0.0 and r["filter_wrap_alone_accel_true"] == ["trilinear", "clamp",
                                                                                             True]


def test_compare_on_cuda_warns_of_gridvolumes_left_at_accel_true(tmp_path, monkeypatch):
    """``rcq compare my_scene.xml --variant cuda_ad_rgb`` with the user's own XML, whose gridvolume does
    not say ``accel`` (Mitsuba's default: true). Before: silent, and volpath's reference read the grid
    through the texture unit's 8-bit weights, a disagreement that is not raycast's. Now a warning names
    how many gridvolumes (included XMLs too; ``$name`` values filled) and the line to add; the bundled
    scenes count 0; LLVM says nothing. (The variant faked in compare alone: no GPU.)"""
    import os
    import types
    import warnings

    from rcq.analysis import compare
    from rcq.io.scene import accelerated_gridvolumes

    folder = os.path.dirname(rcq.scenes.__file__)
    assert [accelerated_gridvolumes(os.path.join(folder, n), {}) for n in rcq.scenes.names()] == [0] * len(
        rcq.scenes.names())
    path = rcq.scenes.path("absorb.xml", out_dir=str(tmp_path))
    text = open(path).read()
    mine = tmp_path / "mine.xml"
    mine.write_text(text.replace('<boolean name="accel" value="false"/>', ""))
    assert accelerated_gridvolumes(str(mine), {}) == 1
    byname = tmp_path / "byname.xml"
    flag, res = '<boolean name="accel" value="false"/>', '<default name="res"'
    byname.write_text(text.replace(flag, flag.replace("false", "$accel"))
                      .replace(res, '<default name="accel" value="true"/>\n    ' + res, 1))
    assert accelerated_gridvolumes(str(byname), {}) == 1 and accelerated_gridvolumes(str(byname),
                                                                                    {"accel": "false"}) == 0

    class Stop(Exception):
        pass

    def stop(scene):
        raise Stop

    monkeypatch.setattr(compare, "_check_comparable", stop)
    for variant, warned in (("cuda_ad_rgb", True), ("llvm_ad_rgb", False)):
        monkeypatch.setattr(compare, "mi", types.SimpleNamespace(variant=lambda v=variant: v))
        with warnings.catch_warnings(record=True) as seen, pytest.raises(Stop):
            warnings.simplefilter("always")
            compare.run_compare(str(mine), str(tmp_path / "out"), res=8)
        hits = [str(w.message) for w in seen if "leave accel at true" in str(w.message)]
        assert bool(hits) == warned, hits
        if warned:
            assert "1 gridvolume(s)" in hits[0] and '<boolean name="accel" value="false"/>' in hits[0]


def test_a_plain_render_keeps_no_padding_index(tmp_path):
    """A scene loaded and rendered without gradients (``mi.render(mi.load_file("absorb.xml"))``). With the
    lookup gathered from the device tensor through :func:`padding_index`, that index (4 bytes per padded
    voxel, 0.5 GiB for a 512^3 grid) stayed cached on the device after every load, gradients or not. Now the
    lookup's gather computes each padded element's voxel in its kernel (:func:`padded_gather`): nothing is
    kept, and the padded values are NumPy's edge padding bit for bit (shapes with one-voxel axes too)."""
    import mitsuba as mi

    from rcq.volume import lookup
    from tests.conftest import grid_scene

    for shape in ((7, 10, 13), (1, 1, 1), (1, 5, 2)):
        d = np.random.default_rng(1).random(shape).astype(np.float32)
        got = np.array(lookup.padded_gather(mi.Float(d.ravel()), shape[::-1]))
        assert np.array_equal(got, np.pad(d, lookup.PAD, mode="edge").ravel())
    lookup._PADDING_INDEX.clear()
    scene = mi.load_dict(grid_scene(np.random.default_rng(2).random((9, 9, 9)), env=[1, 1, 1], res=(8, 8)))
    assert np.array(mi.render(scene, seed=0)).min() < 0.9
    assert lookup._PADDING_INDEX == {}

"""Review 84: a second look at review72-81 (the SIGTERM/Ctrl-C watching thread, volpath's null-collision
estimate on scenes it was not written for, the pre-integration depth table at exact zeros and ones)."""

import os
import signal
import threading
import time

import mitsuba as mi
import numpy as np
import pytest

import rcq.cli as cli
from rcq.errors import native_work

T = mi.ScalarTransform4f

# ---------------------------------------------------------------------------------------------------------
# 1. the watching thread (rcq.cli._watch_signals), driven through its pipe: no process is signalled or ended


def _watch(monkeypatch, work, grace=0.2, signum=signal.SIGINT):
    """Run the watcher on a pipe holding ``signum``'s byte while ``work()`` runs in this thread; what
    ``_stop_now`` was called with (the process is not ended: it is replaced)."""
    stops = []
    monkeypatch.setattr(cli, "_stop_now", lambda terminated, g: stops.append((terminated, g)))
    r, w = os.pipe()
    watcher = threading.Thread(target=cli._watch_signals, args=(r, grace), daemon=True)
    try:
        work(lambda: os.write(w, bytes([signum])), watcher)
    finally:
        os.close(w)
        watcher.join(5)
    assert not watcher.is_alive()  # the write end closed: the watcher returns and closes its end
    with pytest.raises(OSError):
        os.fstat(r)
    return stops


def _stuck(seconds):
    def work(send, watcher):
        with native_work():
            watcher.start()
            send()
            time.sleep(seconds)  # the "kernel"
    return work


def test_a_render_still_running_past_the_grace_is_stopped_with_its_signal(monkeypatch):
    """A user's ``rcq render`` of a dense volpath medium gets Ctrl-C (Python's own handler) or SIGTERM
    (rcq's ``_on_sigterm``) and the kernel goes on: the watcher stops the process once the grace (0.2 s here)
    has passed, as interrupted (130) or terminated (143). Held before this review; the baseline for the
    tests below. (session 36: the kernel sleeps 0.5 s, not 0.8: still 0.3 s past the grace for the watcher to
    wake in, 1.5 times the grace)"""
    prev = signal.signal(signal.SIGTERM, cli._on_sigterm)
    try:
        assert _watch(monkeypatch, _stuck(0.5)) == [(False, 0.2)]
        assert _watch(monkeypatch, _stuck(0.5), signum=signal.SIGTERM) == [(True, 0.2)]
    finally:
        signal.signal(signal.SIGTERM, prev)


def test_a_render_that_returns_within_the_grace_is_left_to_unwind(monkeypatch):
    """The kernel returns 0.05 s after the Ctrl-C, inside the grace of 0.5 s: nothing is stopped (the main
    thread's KeyboardInterrupt unwinds as before). A Ctrl-C outside any render (native_work.active 0) is
    never watched. Both held."""
    assert _watch(monkeypatch, _stuck(0.05), grace=0.5) == []

    def idle(send, watcher):
        watcher.start()
        send()
        time.sleep(0.4)
    assert _watch(monkeypatch, idle) == []


def test_nested_native_work_watches_the_innermost_call(monkeypatch):
    """native_work inside native_work (a render inside a marked sequence): a signal in the inner call, which
    returns within the grace while the outer one goes on, stops nothing (the main thread is back in Python,
    where the KeyboardInterrupt is raised); the outer call's number is back in ``active`` after it. Held."""
    def work(send, watcher):
        with native_work() as outer:
            outer_id = native_work.active
            with native_work():
                watcher.start()
                send()
                time.sleep(0.05)
            assert native_work.active == outer_id
            time.sleep(0.6)
        assert native_work.active == 0 and outer is not None
    assert _watch(monkeypatch, work, grace=0.2) == []


def test_a_programs_own_sigint_handler_is_not_overruled(monkeypatch):
    """A program calls ``rcq.cli.main(["render", ...])`` with its own SIGINT handler (one that notes the
    Ctrl-C and lets the work finish: "stop after this image"). Python's C handler writes the wakeup fd for
    every handled signal, so before this review the watcher stopped the whole program 3 s into a long render
    (os._exit(130): the program's handler ran never, its other work lost): ``_stop_now`` was called once here.
    Now only a signal whose handler raises the interrupt rcq unwinds by (Python's default_int_handler,
    rcq's _on_sigterm) is watched: not called. The same for a SIGTERM handler of the program's own.
    (session 36: the kernel sleeps 0.5 s, not 0.6, as in the baseline above, where the watcher does stop it)"""
    noted = []
    prev_int = signal.signal(signal.SIGINT, lambda *_: noted.append("int"))
    prev_term = signal.signal(signal.SIGTERM, lambda *_: noted.append("term"))
    try:
        assert _watch(monkeypatch, _stuck(0.5)) == []
        assert _watch(monkeypatch, _stuck(0.5), signum=signal.SIGTERM) == []
    finally:
        signal.signal(signal.SIGINT, prev_int)
        signal.signal(signal.SIGTERM, prev_term)


def test_a_wakeup_fd_already_in_use_is_left_as_it_was():
    """A program (asyncio's loop, for one) holds Python's wakeup fd and calls rcq's command: rcq sets no
    watcher, and the program's fd is the wakeup fd during and after the command; with none set before, none
    after. Held."""
    r, w = os.pipe()
    os.set_blocking(w, False)
    before = signal.set_wakeup_fd(w)
    try:
        threads = threading.active_count()
        with cli._stuck_renders_stopped():
            assert signal.set_wakeup_fd(w) == w  # still the program's (set back to itself)
            assert threading.active_count() == threads
        assert signal.set_wakeup_fd(w) == w
    finally:
        signal.set_wakeup_fd(before)
        os.close(r)
        os.close(w)
    assert before == -1
    with cli._stuck_renders_stopped():
        pass
    assert signal.set_wakeup_fd(-1) == -1


def _launched_kernel():
    """A kernel Dr.Jit's LLVM backend launches and returns from (``dr.eval`` returns at once where Dr.Jit has 2
    threads or more; with 1 it runs the kernel itself), 2^14 lanes of a symbolic loop of 20000 steps: 0.63 s of
    CPU in the suite's build (10000 steps 0.31 s, measured at load 13, where their wall time was 0.9 s), so about
    0.3 s on 2 idle threads, 6 times the 0.05 s in which the watcher below decides."""
    import drjit as dr

    _, x = dr.while_loop(state=(mi.UInt32(0), dr.arange(mi.Float, 2 ** 14)), cond=lambda i, x: i < 20000,
                         body=lambda i, x: (i + 1, dr.fma(x, 0.999999, 1e-3)))
    dr.eval(x)
    return x


def test_a_signal_raised_as_the_render_returns_with_its_kernel_running_still_stops_it(monkeypatch):
    """Session 35 (test_review73's SIGTERM went on past 20 s in session 34's cold fresh clone): ``mi.render``
    returns once Dr.Jit has launched volpath's kernel, and with an empty kernel cache a SIGTERM or Ctrl-C lands
    while LLVM still builds it, so Python's handler raises the interrupt as ``mi.render`` returns, the kernel
    running. Before: the interrupt left the marked call at once, the watcher saw no render under way and
    stopped nothing (``[]`` here), and the process ran the kernel to its end with the GIL held (minutes; 2 of
    5 and 5 of 6 cold runs of that test and its child, 0 of 5 and 0 of 6 now). Now, watched, the call waits for
    its kernel with the GIL released, and the watcher stops the process past its grace (0.02 s here, the
    kernel 0.3 s): as a kernel that never returned. Unwatched (a program's own call), it leaves at once, as
    before; ``rcq.cli._stuck_renders_stopped`` sets the watch while installed and not when the wakeup fd is
    another's."""
    import drjit as dr

    monkeypatch.setattr(native_work, "watched", 1, raising=False)  # (as the command's _stuck_renders_stopped)
    threads = dr.thread_count()
    dr.set_thread_count(2)  # (launched and left running, as on CI's 2 cores; its length not the machine's)
    prev = signal.signal(signal.SIGTERM, cli._on_sigterm)

    def work(send, watcher):
        with pytest.raises(KeyboardInterrupt):
            with native_work():
                watcher.start()
                _launched_kernel()
                send()
                raise cli._Terminated  # (rcq's handler, as mi.render returns; Ctrl-C's is the same path)
    try:
        # (grace 0.02: the watcher's first look, after its 0.05 s sleep, decides)
        assert _watch(monkeypatch, work, grace=0.02, signum=signal.SIGTERM) == [(True, 0.02)]
        monkeypatch.setattr(native_work, "watched", 0, raising=False)
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            with native_work():
                _launched_kernel()
                raise KeyboardInterrupt
        left = time.monotonic() - t0
        dr.sync_thread()
        ended = time.monotonic() - t0
        assert left < ended / 2, (left, ended)  # (not waited for: dr.eval's 0.02 s and the loop's tracing)
    finally:
        signal.signal(signal.SIGTERM, prev)
        dr.sync_thread()
        dr.set_thread_count(threads)
    with cli._stuck_renders_stopped():
        assert native_work.watched == 1
    assert native_work.watched == 0
    r, w = os.pipe()
    os.set_blocking(w, False)
    before = signal.set_wakeup_fd(w)
    try:
        with cli._stuck_renders_stopped():
            assert native_work.watched == 0  # (another's wakeup fd: no watcher, nothing waited for)
    finally:
        signal.set_wakeup_fd(before)
        os.close(r)
        os.close(w)


# ---------------------------------------------------------------------------------------------------------
# 2. the null-collision estimate on scenes it was not written for: never an error


def _grid8():
    g = np.full((8, 8, 8, 1), 0.5, np.float32)
    g[0, 0, 0, 0] = 100.0
    return g


def _medium(grid, to_world=None):
    return {"type": "heterogeneous", "scale": 4.0, "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(grid), "accel": False,
                        "to_world": to_world or T().translate([-1, -1, -1]).scale(2)}}


def _film(**kw):
    return dict({"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"}}, **kw)


LOOK = T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])
CUBE = {"cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": _medium(_grid8())}}
SCENES = {
    "orthographic": ({"type": "orthographic", "to_world": LOOK.scale([1.5, 1.5, 1]), "film": _film()}, CUBE),
    "thinlens": ({"type": "thinlens", "fov": 40, "aperture_radius": 0.1, "focus_distance": 4, "to_world": LOOK,
                  "film": _film()}, CUBE),
    "crop window": ({"type": "perspective", "fov": 40, "to_world": LOOK,
                     "film": _film(crop_offset_x=0, crop_offset_y=0, crop_width=3, crop_height=5)}, CUBE),
    # (the sensor names the medium it is in: without, volpath's rays start in no medium and leave the cube into its
    # exterior, none: no null collisions, which the estimate follows since review107, tests/test_review107.py)
    "camera inside": ({"type": "perspective", "fov": 40, "film": _film(), "medium": {"type": "ref", "id": "m"},
                       "to_world": T().look_at(origin=[0, 0, 0], target=[0, 0, -1], up=[0, 1, 0])},
                      {"m": _medium(_grid8()),
                       "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "m"}}}),
    "two media": ({"type": "perspective", "fov": 40, "to_world": LOOK, "film": _film()},
                  {"a": {"type": "cube", "to_world": T().translate([-0.5, -0.5, -0.5]).scale(0.5),
                         "bsdf": {"type": "null"}, "interior": _medium(_grid8(), T().translate([-1, -1, -1]))},
                   "b": {"type": "cube", "to_world": T().translate([0.5, 0.5, 0.5]).scale(0.5),
                         "bsdf": {"type": "null"}, "interior": _medium(_grid8(), T())}}),
    "rgb sigma_t": ({"type": "perspective", "fov": 40, "to_world": LOOK, "film": _film()},
                    {"cube": {"type": "cube", "bsdf": {"type": "null"},
                              "interior": _medium(np.concatenate([_grid8(), 0.5 * _grid8(), 2 * _grid8()], axis=3))}}),
    "homogeneous": ({"type": "perspective", "fov": 40, "to_world": LOOK, "film": _film()},
                    {"cube": {"type": "cube", "bsdf": {"type": "null"},
                              "interior": {"type": "homogeneous", "sigma_t": 1.0, "scale": 1e7}}}),
    "radiancemeter": ({"type": "radiancemeter", "origin": [0, 0, 4], "direction": [0, 0, -1],
                       "film": _film(width=1, height=1)}, CUBE),
}


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("name", list(SCENES))
def test_the_estimate_on_other_cameras_and_media_warns_or_stays_quiet(name):
    """volpath's null-collision estimate (rcq.analysis.collisions) on a scene of each kind: an 8^3 grid of 0.5
    (scale 4, majorant 400 from one voxel of 100) seen by an orthographic, thin-lens, cropped, or inside
    camera, two such media, an RGB grid whose channels differ (rcq cannot read it: quiet), a homogeneous
    medium at scale 1e7 (no null collisions: quiet), a radiancemeter's one ray. Each returns an estimate or
    None, never an error; where a ray crosses a whole box along an axis its count is the closed form of
    tests/test_review73 (398 (1 - e^-4) / 2 = 195.4), the camera inside sees half the chord
    (398 (1 - e^-2) / 2 = 172.1) on its central rays, and the crop window's pixels are the window's (3x5).
    All held."""
    import math

    from rcq.analysis.collisions import render_estimate, render_warning

    sensor, shapes = SCENES[name]
    scene = mi.load_dict({"type": "scene", "sensor": sensor, **shapes})
    est = render_estimate(scene, 16)
    warning = render_warning(scene, mi.load_dict({"type": "volpath"}), 16)
    assert warning is None  # 8x8 at 16 spp: well under a minute
    if name in ("rgb sigma_t", "homogeneous"):
        assert est is None
        return
    assert est is not None and np.isfinite(est["total"]) and est["per_path"] > 0
    full = 398.0 * (1 - math.exp(-4.0)) / 2.0
    if name == "radiancemeter":
        assert est["per_path"] == pytest.approx(full, rel=1e-3)
    if name == "orthographic":  # parallel rays along z: each of the box's pixels crosses it whole
        assert est["per_path"] == pytest.approx(full, rel=1e-3)
    if name == "camera inside":
        assert 398.0 * (1 - math.exp(-2.0)) / 2.0 * 0.99 < est["per_path"] < full
    if name == "crop window":
        assert est["pixels"] == (3, 5)


# ---------------------------------------------------------------------------------------------------------
# 3. the pre-integration depth table at exact zeros and ones


@pytest.mark.parametrize("value", [0.0, 0.42, 1.0])
def test_partial_segments_of_exactly_opaque_and_transparent_entries(value):
    """A grid of one exact value (0, 0.42 or 1: the TF's ends and between) under a TF of opacity exactly 1
    or exactly 0 there, pre-integrated at f = 0.5, crossed by chords of 0 to 2 steps (partial segments down
    to 1e-6 of a step take their optical depth from the depth table's log-sum-exp, whose entries are capped
    at 1e30). Opacity 1: every chord of positive length is opaque (T = 0, colour the TF's 1, no NaN from
    1e30 - 1e30); opacity 0: T = 1 and colour 0 exactly; the empty chord: T = 1. Held."""
    from rcq.march.march import march
    from rcq.optics.transfer import LinearTF
    from rcq.options import RaycastOptions
    from rcq.renderer import make_plan
    from rcq.volume.grid import Grid

    M = np.eye(4)
    M[:3, :3] *= 0.5
    M[:3, 3] = 0.5
    grid = Grid(data=np.full((12, 12, 12), value, np.float32), to_local=M)
    grid.store()
    h = grid.voxel_length
    L = np.array([0.0, 1e-6, 0.003, 0.1, 0.9, 2.0]) * (h / 0.5)
    d = np.tile(np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0), (len(L), 1))
    o = np.stack([1.0 - L / np.sqrt(2.0), np.zeros(len(L)), -np.ones(len(L))], 1) - 3.0 * d
    # The chord of each float32 ray as given, in exact arithmetic (the box is [-1, 1]^3, the rays in y = 0):
    # the "empty" one (L = 0) rounds to a ray that cuts the box's edge by 1.7e-7, which the march, since
    # review120 computes the box's slabs in float64, sees (opaque: T = 0), where the float32 slab test
    # rounded it to nothing.
    from fractions import Fraction

    chord = []
    for oi, di in zip(o.astype(np.float32), d.astype(np.float32), strict=True):
        (ox, oz), (dx, dz) = (Fraction(float(v)) for v in oi[[0, 2]]), (Fraction(float(v)) for v in di[[0, 2]])
        tx, tz = sorted(((-1 - ox) / dx, (1 - ox) / dx)), sorted(((-1 - oz) / dz, (1 - oz) / dz))
        chord.append(float(max(min(tx[1], tz[1]) - max(tx[0], tz[0]), 0)))
    chord = np.array(chord)
    assert 0 < chord[0] < 1e-6 and np.all(chord[1:] > 0)
    for alpha in (1.0, 0.0):
        tf = LinearTF(np.array([[0, 1, 1, 1, alpha], [1, 1, 1, 1, alpha]], float))
        opts = RaycastOptions(tf=tf, order="preintegrated", termination=0.0, preintegration_table=64,
                              samples_per_voxel=0.5)
        C, Tr, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                         mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
        C, Tr = np.array(C, np.float64).T, np.array(Tr, np.float64)
        assert np.isfinite(C).all() and np.isfinite(Tr).all()
        want_T = np.where(chord > 0, 1.0 - alpha, 1.0)
        np.testing.assert_array_equal(Tr, want_T)
        np.testing.assert_allclose(C, (1.0 - want_T)[:, None] * np.ones(3), atol=1e-6)


# ---------------------------------------------------------------------------------------------------------
# 4. memory estimates of a 512^3 grid (arithmetic only: available_memory is replaced, nothing is allocated)


def test_memory_estimates_of_a_512_cubed_grid(monkeypatch):
    """A user loads a 512^3 scan (134,217,728 voxels). rcq's own storage on LLVM: 4.5 bytes a voxel
    (GRID_BYTES) + 20 MiB for the first render = 603,979,776 + 20,971,520 = 624,951,296 bytes (0.58 GiB;
    CUDA, with its host copy, 8.5 bytes a voxel: 1,161,822,208); refused at one byte less available, not at
    that. Its .vol (one channel) 8.5 bytes a voxel + 20 MiB = 1,161,822,208 bytes; order=pre's RGBA grid
    over the padded 518^3 (138,991,832 voxels) at 24 bytes = 3,335,803,968. The data format (float16,
    uint8) is not part of either estimate: review74 measured 4.2 to 4.5 bytes a voxel in float16 and
    2.5 + 78 MiB in uint8, so the uint8 figure at 512^3 (417 MB) is 1.5 times under the estimate (a
    refusal on the safe side). Held."""
    import struct

    import rcq.io.volfile as volfile
    import rcq.volume.grid as grid
    from rcq.errors import OptionError, SceneError

    voxels = 512**3
    assert voxels == 134_217_728
    need = 603_979_776 + 20_971_520
    for avail, refused in ((need - 1, True), (need, False)):
        monkeypatch.setattr(volfile, "available_memory", lambda a=avail: a)
        if refused:
            with pytest.raises(SceneError, match=r"512x512x512 grid needs about 0\.6 GiB .*4\.5 bytes per voxel"):
                grid._check_memory((512, 512, 512, 1))
        else:
            grid._check_memory((512, 512, 512, 1))
    monkeypatch.setattr(grid.mi, "variant", lambda: "cuda_ad_rgb")
    monkeypatch.setattr(volfile, "available_memory", lambda: 1_161_822_208 - 1)
    with pytest.raises(SceneError, match=r"8\.5 bytes per voxel"):
        grid._check_memory((512, 512, 512, 1))
    monkeypatch.undo()

    pre = 518**3 * 24
    assert pre == 3_335_803_968
    monkeypatch.setattr(volfile, "available_memory", lambda: pre - 1)
    monkeypatch.setattr(grid.dr, "flush_malloc_cache", lambda: None)
    with pytest.raises(OptionError, match=r"about 3\.1 GiB more \(24 bytes per voxel\)"):
        grid.check_pre_memory((512, 512, 512))
    monkeypatch.setattr(volfile, "available_memory", lambda: pre)
    grid.check_pre_memory((512, 512, 512))
    monkeypatch.undo()

    import tempfile

    with tempfile.TemporaryDirectory() as tmp:  # a header alone: check_vol refuses on the size before the data
        path = os.path.join(tmp, "big.vol")
        with open(path, "wb") as fh:
            fh.write(b"VOL" + struct.pack("<BiiiiiffffffB", 3, 1, 512, 512, 512, 1, 0, 0, 0, 1, 1, 1, 0)[:-1])
        with pytest.raises(SceneError, match=r"needs about 1\.1 GiB \(8\.5 bytes per voxel"):
            volfile.check_vol(path, memory=1_161_822_208 - 1)


# ---------------------------------------------------------------------------------------------------------
# 5. the nested-media warning on touching, coincident and adjacent shapes: no false alarms


def _media_scene(shapes):
    d = {"type": "scene", "m1": {"type": "homogeneous", "id": "m1", "sigma_t": 1.0},
         "m2": {"type": "homogeneous", "id": "m2", "sigma_t": 1.0}}
    return mi.load_dict({**d, **shapes})


def _ref(i):
    return {"type": "ref", "id": i}


NOT_NESTED = {
    "coincident cubes": {"b": {"type": "cube"}},
    "adjacent cubes sharing a face": {"b": {"type": "cube", "to_world": T().translate([2, 0, 0])}},
    "a cube in the sphere's box, outside the sphere": {
        "b": {"type": "cube", "to_world": T().translate([0.9, 0.9, 0.9]).scale(0.1)}},
    "nested, its exterior given": {"b": {"type": "sphere", "radius": 0.5, "exterior": _ref("m1")}},
}


@pytest.mark.parametrize("name", list(NOT_NESTED))
def test_the_nested_media_warning_raises_no_false_alarm(name):
    """Shape 'a' (a unit cube, or a unit sphere for the third case) with medium m1 and shape 'b' with m2:
    coincident with it, beside it sharing a face, in a corner of the sphere's bounding box but outside the
    sphere, or nested inside and naming m1 as its exterior. None is a shape whose rays lose m1: no warning.
    A sphere of radius 0.5 nested without the exterior is warned of (the check is live). Held."""
    from rcq.march.extent import unnested_interiors

    outer = {"type": "sphere" if "sphere" in name else "cube", "bsdf": {"type": "null"}, "interior": _ref("m1")}
    b = {**NOT_NESTED[name]["b"], "bsdf": {"type": "null"}, "interior": _ref("m2")}
    assert unnested_interiors(_media_scene({"a": outer, "b": b})) == []
    nested = {"type": "sphere", "radius": 0.5, "bsdf": {"type": "null"}, "interior": _ref("m2")}
    got = unnested_interiors(_media_scene({"a": outer, "b": nested}))
    assert [(s.id(), o.id()) for s, o in got] == [("b", "a")]


# ---------------------------------------------------------------------------------------------------------
# 6. rcq render's dense-medium warning: the media's bound before any grid is read


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_the_warning_reads_no_grid_where_the_media_bound_it_below_the_threshold(monkeypatch):
    """A user renders a scene with volpath (``rcq render scene.xml`` of its own volpath): before the render,
    rcq estimated its null collisions by reading every grid as raycast does, lookup and all: 0.9 s and 61 MiB
    of peak memory more at 192^3 (review84, measured), about 1 GiB at 512^3, for a warning that was then
    silent. Now the media's bound (majorant x the diagonal of sigma_t's box, summed: here 4 x 100 x 2 sqrt(3)
    = 1386 a path at most, 8x8 at 1 spp: 8.9e4 null collisions, 0.03 s at 3e6 a second) comes first and the
    grids are not read (render_estimate not called) where it is under the warning's 60 s; the bound is at
    least the estimate's per_path on every scene of section 2; and absorb.xml at scale 1e7 (bound 1.7e7 a
    path) still reads them and warns."""
    import rcq.analysis.collisions as col
    import rcq.scenes
    from rcq.io.scene import load_scene_with

    vp = mi.load_dict({"type": "volpath"})
    for name, (sensor, shapes) in SCENES.items():
        scene = mi.load_dict({"type": "scene", "sensor": sensor, **shapes})
        est = col.render_estimate(scene, 1)
        bound = col.per_path_bound(scene)
        assert bound is not None, name
        if est is not None:
            assert est["per_path"] <= bound, (name, est, bound)
    scene = mi.load_dict({"type": "scene", "sensor": SCENES["thinlens"][0], **CUBE})
    assert col.per_path_bound(scene) == pytest.approx(400 * 2 * np.sqrt(3), rel=1e-6)
    called = []
    real = col.render_estimate
    monkeypatch.setattr(col, "render_estimate", lambda *a, **k: called.append(a) or real(*a, **k))
    assert col.render_warning(scene, vp, 1) is None and called == []
    dense = load_scene_with(rcq.scenes.path("absorb.xml"), {"scale": "1e7", "res": "32"})
    assert col.render_warning(dense, vp, 64).startswith("volpath is expected") and len(called) == 1


def test_a_python_without_os_set_blocking_runs_the_command_unwatched(monkeypatch):
    """rcq on Windows under Python 3.10 or 3.11 (pyproject: >= 3.10), whose os module has no set_blocking
    (Unix only until 3.12, CPython gh-101881): every command entered ``_stuck_renders_stopped``, whose
    ``os.set_blocking(w, False)`` raised AttributeError outside its try: "rcq: error: module 'os' has no
    attribute 'set_blocking'" for ``rcq render`` and every other command. Now the command runs without the
    watcher (as where the wakeup fd cannot be set), no fd left open and no wakeup fd set."""
    monkeypatch.delattr(os, "set_blocking")
    fds = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None
    ran = []
    with cli._stuck_renders_stopped():
        ran.append(True)
    assert ran == [True]
    assert signal.set_wakeup_fd(-1) == -1
    if fds is not None:
        assert len(os.listdir("/proc/self/fd")) == fds


_SPECTRAL_GREY_CHILD = r"""
import json, sys
import numpy as np
import rcq
rcq.set_variant("llvm_ad_spectral")
import mitsuba as mi
from rcq.io.volfile import write_vol
from rcq.volume.grid import _spectral_grey
rng = np.random.default_rng(1)
v = np.concatenate([rng.uniform(1e-8, 1e4, 20000), np.logspace(-8, 30, 20000), rng.uniform(1e-8, 1, 20000)])
v = v.astype(np.float32)[:39 ** 3].reshape(39, 39, 39, 1)
path = sys.argv[1] + "/g3.vol"
write_vol(path, np.repeat(v, 3, axis=-1))
d = np.array(mi.traverse(mi.load_dict({"type": "gridvolume", "filename": path}))["data"])
g = _spectral_grey(d, "sigma_t")
print(json.dumps({"c01": int(np.count_nonzero(d[..., :2])), "c2": float(np.abs(d[..., 2]).max()),
                  "rel": float(np.max(np.abs(g[..., 0] - v[..., 0]) / v[..., 0]))}))
"""


# slow tier (session 36): the default run keeps _spectral_grey's decoding of Mitsuba's upsampled grey coefficients
# (0, and -5.96e-8 for 0.5) in tests/test_review74.py::test_spectral_grey_decodes_mitsubas_upsampling
@pytest.mark.slow
def test_grey_grids_of_every_magnitude_decode_in_a_spectral_variant(tmp_path):
    """A user renders in llvm_ad_spectral a .vol of 3 equal channels whose values run from 1e-8 to 1e30
    (59,319 voxels: uniform to 1e4, log-spaced to 1e30, uniform to 1): Mitsuba's upsampled coefficients are
    exactly 0 in the first two channels of every voxel and at most 5.96e-8 in the third (under
    SPECTRAL_GREY_COEFF, 1e-6), so none is refused as coloured, and _spectral_grey gives back each value within
    1.2e-7 relatively (float32 rounding of scale/2 times Mitsuba's 0.5 +- 1.5e-8). Held."""
    import json
    import subprocess
    import sys

    if "llvm_ad_spectral" not in mi.variants():
        pytest.skip("this Mitsuba build has no llvm_ad_spectral")
    run = subprocess.run([sys.executable, "-c", _SPECTRAL_GREY_CHILD, str(tmp_path)], capture_output=True,
                         text=True, timeout=300, cwd=str(tmp_path),  # not the checkout: it hides the installed rcq
                         env={**os.environ,
                              "PYTHONPATH": os.path.dirname(os.path.dirname(os.path.abspath(cli.__file__)))})
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["c01"] == 0 and out["c2"] <= 1e-6 and out["rel"] < 2.5e-7, out


def test_the_estimates_rays_of_an_offset_crop_window_are_the_full_films_pixels_there():
    """The estimate's rays (rcq.analysis.offsets.pixel_rays, sample_ray at (x + 0.5) / crop width) of a film
    8x8 cropped to 3x4 at offset (5, 2): Mitsuba's projective cameras map the unit square onto the crop
    window, so they are exactly the full film's rays of columns 5 to 7, rows 2 to 5 (difference 0.0). Held."""
    from rcq.analysis.offsets import pixel_rays

    def scene(**film):
        return mi.load_dict({"type": "scene", "sensor": {"type": "perspective", "fov": 40, "to_world": LOOK,
                                                         "film": _film(**film)}})
    _, full, _ = pixel_rays(scene())
    _, crop, (H, W) = pixel_rays(scene(crop_offset_x=5, crop_offset_y=2, crop_width=3, crop_height=4))
    assert (H, W) == (4, 3)
    np.testing.assert_array_equal(crop, full.reshape(8, 8, 3)[2:6, 5:8].reshape(-1, 3))


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_the_warning_is_silent_where_the_camera_rays_never_reach_the_medium():
    """A user renders with volpath a dense medium (8^3 grid of 0.5 with one voxel of 1e6, scale 4: majorant
    4e6) at 64x64 and 16 spp. In full view: 1.58e6 null collisions a path, warned of (held). Behind an opaque
    diffuse rectangle that covers the whole view, or with the camera's far_clip (2) short of the box (which
    starts at 3): volpath's camera rays end at the wall or escape, and make none; before this review the
    estimate followed them through the wall and past the clip, 1.58e6 a path, and warned of hours of null
    collisions. Now both are silent (None), and a null-BSDF wall (volpath passes through it) still warns."""
    from rcq.analysis.collisions import render_estimate, render_warning

    g = np.full((8, 8, 8, 1), 0.5, np.float32)
    g[0, 0, 0, 0] = 1e6

    def scene(extra, far=1e4):
        return mi.load_dict({
            "type": "scene", **extra,
            "sensor": {"type": "perspective", "fov": 40, "far_clip": far, "to_world": LOOK,
                       "film": _film(width=64, height=64)},
            "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": _medium(g)}})

    def wall(bsdf):
        return {"wall": {"type": "rectangle", "to_world": T().translate([0, 0, 2]).scale(3), "bsdf": {"type": bsdf}}}

    vp = mi.load_dict({"type": "volpath"})
    plain = scene({})
    assert render_estimate(plain, 16)["per_path"] == pytest.approx(1.58e6, rel=0.01)
    assert render_warning(plain, vp, 16) is not None
    assert render_warning(scene(wall("null")), vp, 16) is not None
    assert render_estimate(scene(wall("diffuse")), 16) is None
    assert render_warning(scene(wall("diffuse")), vp, 16) is None
    assert render_warning(scene({}, far=2.0), vp, 16) is None

"""Review 57: users' own volume data handed to rcq from Python (arrays, tensors, ``Scan``) and from files."""

import re

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f


def _grid(k: float = 1.0):
    rng = np.random.default_rng(3)
    g = np.zeros((8, 10, 12), np.float32)
    g[2:6, 2:8, 3:10] = rng.random((4, 6, 7)) * 2 * k
    return g


def _scene(integrator, data):
    med = {"type": "heterogeneous", "albedo": 0.0,
           "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                       "to_world": T().translate([-1, -1, -1]).scale(2)}}
    return mi.load_dict({"type": "scene", "integrator": integrator, "med": med,
                         "env": {"type": "constant", "radiance": 1.0},
                         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "med"}},
                         "sensor": {"type": "perspective", "fov": 40,
                                    "to_world": T().look_at(origin=[0.3, 0.4, 4], target=[0, 0, 0], up=[0, 1, 0]),
                                    "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                             "rfilter": {"type": "box"}}}})


def _render(scene):
    return np.array(mi.render(scene, spp=1, seed=1), dtype=np.float64)[..., :3]


def test_new_grid_data_whose_jit_index_is_recycled_is_rendered_not_the_old():
    """A user tries grids in turn through ``mi.traverse``, putting the first one back after each:
    ``params[key] = b; params.update(); mi.render(scene); params[key] = mi.TensorXf(a); params.update()``,
    ``b`` a NumPy array. Dr.Jit hands out the JIT indices of freed arrays again (last freed, first reused):
    a new ``b`` got the index of the data last rendered, which the assignment of ``a`` had freed, and raycast
    (and rcq_exact, changed alike) knew their data by that index alone. Before: the third try's image was
    the second's, silently (max difference to a fresh scene of its data: 0.47; in a longer session of
    tries, a grid holding NaN that got a recycled index rendered as the old data, not refused). Now the
    integrators keep the arrays they read, so that an index cannot be handed out again while it names their
    data: each render equals the fresh scene's (max difference 0)."""
    scene = _scene({"type": "raycast"}, _grid())
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    _render(scene)
    for k in (3.0, 0.5, 2.0, 4.0, 1.2, 0.7):
        params[key] = _grid(k)[..., None]
        params.update()
        img = _render(scene)
        fresh = _render(_scene({"type": "raycast"}, _grid(k)))
        assert np.abs(img - fresh).max() < 1e-6, (k, np.abs(img - fresh).max())
        params[key] = mi.TensorXf(_grid(1.5)[..., None])  # frees the array last rendered
        params.update()


def test_a_scan_built_from_python_takes_array_likes_and_names_a_wrong_geometry():
    """A user builds ``rcq.io.readers.Scan(data=..., spacing=..., origin=..., direction=...)`` from Python
    and hands it to ``rcq.scan.prepare``. Before: voxels given as a list of lists or an ``mi.TensorXf``
    raised ``AttributeError: 'list' object has no attribute 'ndim'`` (``'TensorXf' object has no attribute
    'size'``); a spacing of two numbers ``ValueError: cannot reshape array of size 2 into shape (3,)``; a
    zero direction matrix rendered into Mitsuba's ``invalid lookat transformation`` naming a temporary
    scene file, and a repeated axis into "the gridvolume's bounding box ... is flat". Now array-likes are
    read as arrays (the list and the tensor give the NumPy array's image: max difference 0), one spacing
    number is isotropic, a (Z, Y, X, 1) tensor (as ``mi.traverse`` gives a grid) is its one channel (before:
    "expected a 3D scalar volume"), and a wrong geometry is a SceneError naming the parameter."""
    import rcq.scan as S
    from rcq.errors import SceneError
    from rcq.io.readers import Scan

    g = _grid(40.0)

    def image(data, **geometry):
        scan = Scan(data=data, **{"spacing": (1, 1, 1), "origin": (0, 0, 0), "direction": np.eye(3), **geometry},
                    source="mine")
        return S.render_scan(S.prepare(scan, res=16))

    ref = image(g)
    assert ref[..., :3].std() > 1e-3
    assert np.abs(image(g.tolist()) - ref).max() == 0
    assert np.abs(image(mi.TensorXf(g)) - ref).max() == 0
    assert np.abs(image(g, spacing=1.0) - ref).max() == 0
    assert np.abs(image(mi.TensorXf(g[..., None])) - ref).max() == 0  # mi.traverse's (Z, Y, X, 1)
    with pytest.raises(SceneError, match=r"shape \(8, 10, 12, 3\) \(a 4D array: \(Z, Y, X, 1\)"):
        Scan(data=np.repeat(g[..., None], 3, axis=3), spacing=1, origin=(0, 0, 0), direction=np.eye(3))
    for geometry, said in (({"spacing": (1, 2)}, "'spacing' must be one number or three \\(x, y, z\\)"),
                           ({"origin": (0, 0)}, "'origin' must be three numbers"),
                           ({"direction": np.eye(2)}, "'direction' must be a 3x3 matrix"),
                           ({"direction": np.zeros((3, 3))}, "axis directions .* are not independent"),
                           ({"direction": np.array([[1, 1, 0], [0, 0, 0], [0, 0, 1.0]])}, "not independent")):
        try:
            Scan(data=g, **{"spacing": (1, 1, 1), "origin": (0, 0, 0), "direction": np.eye(3), **geometry},
                 source="mine")
        except SceneError as exc:
            assert re.search(said, str(exc)) and "'mine'" in str(exc), str(exc)
        else:
            raise AssertionError(f"{geometry} was accepted")


def test_a_vol_file_with_a_box_of_its_own_read_as_a_scan_says_the_box_is_not_used(tmp_path):
    """A user has a Mitsuba ``.vol`` whose header carries a box of its own (Mitsuba 0.6's files, or one
    written for gridvolume's ``use_grid_bbox``): 12x10x8 voxels in (-0.5, -0.2, -0.3) .. (0.9, 0.4, 0.2),
    and renders it with ``rcq render smoke.vol``. Mitsuba 3's gridvolume does not use that box unless
    ``use_grid_bbox`` is set; rcq reads the voxels as 1 mm cubes. Before: silently, so the image was of a
    12x10x8 mm box, not the file's 1.4 x 0.6 x 0.5 (aspect 1.5:1.25:1 against 2.8:1.2:1). Now a warning
    names the box and the spacing that renders it (0.116667,0.06,0.0625); given that spacing, the scan's box is
    the file's size and nothing is said; a file of Mitsuba 3's VolumeGrid.write (box [0, 1]^3) says
    nothing either."""
    import struct
    import warnings

    from rcq.io.readers import read_scan

    g = _grid()
    mi.VolumeGrid(g[..., None]).write(str(tmp_path / "plain.vol"))
    head = (tmp_path / "plain.vol").read_bytes()
    assert struct.unpack("<6f", head[24:48]) == (0, 0, 0, 1, 1, 1)
    (tmp_path / "smoke.vol").write_bytes(head[:24] + struct.pack("<6f", -0.5, -0.2, -0.3, 0.9, 0.4, 0.2) + head[48:])
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        scan = read_scan(str(tmp_path / "smoke.vol"))
        plain = read_scan(str(tmp_path / "plain.vol"))
    text = [str(w.message) for w in said]
    assert len(text) == 1 and "smoke.vol" in text[0] and "(-0.5, -0.2, -0.3) .. (0.9, 0.4, 0.2)" in text[0], text
    assert "spacing 0.116667,0.06,0.0625" in text[0], text
    assert np.array_equal(scan.data, g) and np.array_equal(plain.data, g)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        placed = read_scan(str(tmp_path / "smoke.vol"), spacing=(1.4 / 12, 0.06, 0.0625))
    box = np.ptp(placed.corners(), axis=0)
    assert np.allclose(box, [1.4, 0.6, 0.5]), box


def test_data_that_float32_cannot_hold_apart_is_refused_naming_the_scan_not_the_tf(tmp_path):
    """A user hands rcq float64 (or int64, uint64) data at a large offset, e.g. counts or timestamps
    ``1e12 + 0..1000``, or values all below float32's normal range (``1e-40 * rand``), as a Scan from Python
    or a .npy file. Mitsuba's grid is float32: 1e12 + 0..1000 becomes one or two values there. Before: the
    preset's TF was refused, "control points 1 and 2 of 'color' (values 1000000000012.1 and
    1000000000995.0) round to the same float32 value", naming points the user never wrote; uint64 data
    near 2^63 (spread 2^40) rendered with its voxels off by up to 50 % of their range, silently. Now the scan
    is refused, saying the spread, the float32 step there and what to do (subtract an offset; scale tiny
    data); data float32 holds within half a step of 8 bits (1e5 + 0..10, 1e7 + integers) renders as
    before."""
    import rcq.scan as S
    from rcq.errors import SceneError
    from rcq.io.readers import Scan, read_scan

    rng = np.random.default_rng(0)
    cases = ((1e12 + rng.random((6, 7, 8)) * 1000, "float32, .*lie 6.55e\\+04 apart.*subtract an offset"),
             ((10**12 + rng.integers(0, 1000, (6, 7, 8))).astype(np.int64), "subtract an offset"),
             (2**63 + rng.integers(0, 2**40, (6, 7, 8), dtype=np.uint64), "subtract an offset"),
             (rng.random((6, 7, 8)) * 1e-40, "below float32's normal range.*scale the data"))
    for data, said in cases:
        with pytest.raises(SceneError, match="scan 'mine': its values " + ("" if "normal" in said else "span ")):
            Scan(data=data, spacing=1, origin=(0, 0, 0), direction=np.eye(3), source="mine")
        with pytest.raises(SceneError, match=said):
            Scan(data=data, spacing=1, origin=(0, 0, 0), direction=np.eye(3), source="mine")
    np.save(tmp_path / "counts.npy", cases[0][0].transpose(2, 1, 0))  # a .npy is indexed [x, y, z]
    with pytest.raises(SceneError, match="counts.npy': its values span"):
        read_scan(str(tmp_path / "counts.npy"))
    for data in (1e5 + rng.random((6, 7, 8)) * 10, (1e7 + rng.integers(0, 255, (6, 7, 8))).astype(np.float64)):
        img = S.render_scan(S.prepare(Scan(data=data, spacing=1, origin=(0, 0, 0), direction=np.eye(3)), res=16))
        assert np.isfinite(img).all() and img[..., :3].std() > 1e-3


def test_a_flat_box_in_a_vol_header_under_use_grid_bbox_is_named(tmp_path):
    """A user's ``.vol`` has a header box of zeros (a writer that leaves it empty) and their XML sets
    ``use_grid_bbox``, so Mitsuba maps the grid into that empty box. Before: "the gridvolume's bounding box
    [0.0, 0.0, 0.0] .. [0.0, 0.0, 0.0] is flat or not finite: its 'to_world' is singular", though the
    to_world was the identity. Now the message names the .vol header's box under use_grid_bbox too."""
    import struct

    from rcq.errors import SceneError
    from rcq.io.scene import load_scene, render

    mi.VolumeGrid(_grid()[..., None]).write(str(tmp_path / "g.vol"))
    head = (tmp_path / "g.vol").read_bytes()
    (tmp_path / "g.vol").write_bytes(head[:24] + struct.pack("<6f", 0, 0, 0, 0, 0, 0) + head[48:])
    (tmp_path / "s.xml").write_text(
        '<scene version="3.0.0"><integrator type="raycast"/>'
        '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>'
        '<integer name="height" value="8"/></film></sensor>'
        '<shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior">'
        '<volume type="gridvolume" name="sigma_t"><string name="filename" value="g.vol"/>'
        '<boolean name="use_grid_bbox" value="true"/></volume></medium></shape></scene>')
    with pytest.raises(Exception) as err:
        render(load_scene(str(tmp_path / "s.xml")), spp=1)
    chain = [err.value, err.value.__cause__]
    assert any(isinstance(e, SceneError) and "(with use_grid_bbox) the box in its .vol file's header is flat"
               in str(e) for e in chain), repr(err.value)


def test_a_scan_path_given_as_a_pathlib_path_is_read(tmp_path):
    """A Python user writes ``rcq.scan.prepare(pathlib.Path("ct.npy"))`` (or ``read_scan(Path)``), as
    pathlib code does. Before: ``AttributeError: 'PosixPath' object has no attribute 'rpartition'`` for
    every format (and a bytes path ``TypeError: a bytes-like object is required, not 'str'``). Now a
    ``Path`` or bytes path is read as its string (the same voxels, source the path's text), and anything
    else is a SceneError naming what a path must be; ``rcq.io.scene.load_scene`` takes a ``Path`` as well
    (before: ``TypeError: load_file(): incompatible function arguments``)."""
    import pathlib

    import rcq.scan as S
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    g = _grid(40.0)
    np.save(tmp_path / "mine.npy", g.transpose(2, 1, 0))
    mi.VolumeGrid(g[..., None]).write(str(tmp_path / "mine.vol"))
    for name in ("mine.npy", "mine.vol"):
        path = pathlib.Path(tmp_path / name)
        scan = read_scan(path)
        assert np.array_equal(scan.data, g) and scan.source == str(path)
        assert np.array_equal(read_scan(bytes(path)).data, g)
    prep = S.prepare(pathlib.Path(tmp_path / "mine.npy"), res=8)
    assert prep.scan.data.shape == g.shape
    with pytest.raises(SceneError, match="the path must be a file or folder name .* got int 5"):
        read_scan(5)
    from rcq.io.scene import load_scene

    xml = S.write(prep, str(tmp_path / "mine.xml"))
    assert load_scene(pathlib.Path(xml)).integrator() is not None  # before: load_file(): incompatible arguments


def test_reader_options_given_with_a_scan_already_read_are_refused():
    """A Python user passes a Scan they built and ``reader={"spacing": (0.5, 0.5, 2)}`` to
    ``rcq.scan.prepare``, expecting the spacing applied. Before: the reader options were dropped silently
    (the scan rendered at its own 1 mm spacing). Now an OptionError names 'reader' and says to set the
    Scan's own fields."""
    import rcq.scan as S
    from rcq.errors import OptionError
    from rcq.io.readers import Scan

    scan = Scan(data=_grid(40.0), spacing=1, origin=(0, 0, 0), direction=np.eye(3))
    with pytest.raises(OptionError, match="'reader' \\('spacing'\\) reads a scan from a path.*Scan\\(..., spacing"):
        S.prepare(scan, res=8, reader={"spacing": (0.5, 0.5, 2)})
    assert S.prepare(scan, res=8, reader={}).scan is scan

"""Quantized compositing and storage precision inside the integrator."""

import numpy as np
import pytest

from rcq.io.scene import load_scene, render
from rcq.options import RaycastOptions
from rcq.volume.classify import classify_voxels, classify_voxels_ref
from tests.conftest import scene_path


def _fog(**d):
    return render(load_scene(scene_path("fog.xml"), **{k: str(v) for k, v in d.items()}))


def test_back_to_front_equals_front_to_back_in_float():
    ftb = _fog(f=4, fog=0.001)
    btf = _fog(f=4, fog=0.001, compositing="back_to_front")
    # Same segments, same samples, the same analytic sum: float rounding only.
    assert np.abs(ftb - btf).max() < 2e-6


def test_fixed_point_converges_to_float():
    flt = _fog(f=4, fog=0.001)
    errs = [np.abs(_fog(f=4, fog=0.001, bits=b) - flt).max() for b in (8, 12, 16, 24)]
    assert errs[0] > errs[1] > errs[2] > errs[3]
    assert errs[3] < 1e-4  # 512 samples, each within an LSB of 2^-24


def test_8_bit_buffer_loses_the_fog_and_brightens_the_far_object():
    # Section 3.5: fog opacity 0.001 per voxel at f = 4 is 2.5e-4 per sample,
    # below half the 8-bit LSB (1/512): every fog sample rounds to 0, so the
    # tunnel's walls vanish and the far block loses its veil.
    flt = _fog(f=4, fog=0.001)
    b8 = _fog(f=4, fog=0.001, bits=8)
    block, wall = (32, 32), (32, 20)
    assert b8[block].sum() > flt[block].sum() + 0.05
    assert np.all(b8[wall] == 0.0) and flt[wall].min() > 0.03


def test_storage_quantization_matches_twin(rng):
    scene = load_scene(scene_path("fog.xml"), order="pre")
    grid = scene.integrator().renderer.grid(scene)
    from rcq.optics.transfer import LinearTF

    tf = LinearTF(np.c_[np.linspace(0, 200, 6), rng.uniform(0, 1, (6, 4)) ** 3])
    for bits, enc in ((6, "linear"), (8, "sqrt"), (12, "linear"), (16, "sqrt")):
        opts = RaycastOptions(order="pre", tf=tf, storage_bits=bits, alpha_encoding=enc)
        got = np.array(classify_voxels(grid, opts, (), (0, 0, 1)), dtype=np.float64)
        ref = classify_voxels_ref(grid, opts, (), (0, 0, 1))
        levels = 2**bits - 1
        # Codes agree except where float32 and float64 round a value lying
        # within rounding of a code boundary differently: at most one code.
        codes = np.abs(np.sqrt(got[..., 3]) - np.sqrt(ref[..., 3])) if enc == "sqrt" else np.abs(got - ref)
        assert codes.max() <= 1.0 / levels + 1e-7
        assert np.mean(codes > 1e-7) < 1e-3


def test_sqrt_encoding_keeps_thin_fog():
    # Fog of opacity 1e-4 per voxel: 8-bit linear storage (LSB 1/255) rounds
    # it to 0; sqrt encoding stores sqrt(1e-4) = 0.01 = 2.55 LSB -> 3/255,
    # squared 1.4e-4: the fog stays, about as 16-bit linear storage has it.
    kw = dict(order="pre", f=2, fog=1e-4)
    ref = _fog(**kw)
    lin8 = _fog(**kw, storage=8)
    sqrt8 = _fog(**kw, storage=8, encoding="sqrt")
    lin16 = _fog(**kw, storage=16)
    wall = (32, 20)
    assert np.all(lin8[wall] == 0.0) and ref[wall].min() > 0
    e = {name: np.abs(img - ref).mean() for name, img in (("lin8", lin8), ("sqrt8", sqrt8), ("lin16", lin16))}
    assert e["sqrt8"] < 0.5 * e["lin8"], e
    assert e["lin16"] < e["sqrt8"], e


@pytest.mark.parametrize("d, words", [
    ({"order": "post", "storage": 8}, "'storage_bits' quantizes the pre-classified RGBA grid"),
    ({"order": "pre", "encoding": "sqrt"}, "alpha_encoding='sqrt' stores sqrt(alpha)"),
    ({"bits": 40}, "'accumulation_bits' must be 0 (float) or an integer from 1 to 32"),
    ({"order": "pre", "storage": 4}, "'storage_bits' must be 0 (float) or an integer from 6 to 16"),
    ({"rounding": "up"}, "'rounding' must be one of 'nearest', 'truncate'"),
])
def test_bad_precision_options(d, words):
    from rcq.errors import OptionError

    with pytest.raises(OptionError) as err:
        load_scene(scene_path("fog.xml"), **{k: str(v) for k, v in d.items()})
    assert words in str(err.value)

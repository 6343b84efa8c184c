"""rcq.composite (rcq.optics.composite.api): float modes against the float64 twin, errors."""

import numpy as np
import pytest

import rcq
from rcq.errors import OptionError
from tests.optics.test_composite_fixed import _sequences


def test_float_modes_match_float64_twin_and_each_other(rng):
    c, a = _sequences(rng)
    bg = rng.uniform(0, 1, 3)
    C_f, A_f = rcq.composite(c, a, bg)
    C_b, _ = rcq.composite(c, a, bg, compositing="back_to_front")
    C_ref, A_ref = rcq.composite_ref(c, a, bg)
    C_ref_b, _ = rcq.composite_ref(c, a, bg, compositing="back_to_front")
    # The two float64 loops are the same analytic sum (report, section 3.2).
    assert np.abs(C_ref - C_ref_b).max() < 1e-12
    # float32 kernels: a few ulps per sample, compensated sums: 1e-6.
    assert np.abs(C_f - C_ref).max() < 1e-6 and np.abs(A_f - A_ref).max() < 1e-6
    assert np.abs(C_b - C_ref).max() < 1e-6
    assert np.abs(C_f - C_b).max() < 2e-6  # front to back and back to front agree


def test_error_falls_as_bits_rise(rng):
    c, a = _sequences(rng, rays=64, n=100)
    a = np.minimum(a, 0.05)  # many small opacities: where precision matters
    C_ref, _ = rcq.composite_ref(c, a)
    errs = []
    for bits in (8, 10, 12, 14, 16, 20, 24):
        C, _ = rcq.composite(c, a, accumulation_bits=bits)
        errs.append(np.abs(C - C_ref).max())
    # A bound: each of the n = 100 steps rounds the sample's colour and opacity and the two written values
    # to N fractional bits, half an LSB each (2^-(N+1)), and an error already in C or T is carried on with a
    # weight of at most 1: |C - C_ref| <= 4 n 2^-(N+1) = 2 n 2^-N.
    bits = (8, 10, 12, 14, 16, 20, 24)
    for b, e in zip(bits, errs, strict=True):
        assert e <= 2 * 100 * 2.0**-b, (b, errs)
    # And it falls as the LSB does (4x per 2 bits): each 4 more bits cut the worst error at least 4x, until
    # float32 inputs (24-bit mantissa) limit it. (Each 2 more bits cutting it in half was too tight for
    # the worst of 64 random rays: seed 1659984537 gave 0.01542 at 8 bits, 0.00776 at 10, 1.99x.)
    for e0, e1 in zip(errs[:3], errs[2:5], strict=True):
        assert e1 < 0.25 * e0, errs
    assert errs[-1] < 1e-6


def test_back_to_front_survives_fog():
    # 1e6 samples of opacity 1e-9 in front of background 1, colour 0: the
    # float back-to-front C += alpha (c - C) keeps C = T = 0.9990005 to 1e-6
    # (the literal C (1 - alpha) would stay at 1 in float32).
    n = 1_000_000
    C, _ = rcq.composite(np.zeros((1, n, 3)), np.full((1, n), 1e-9), [1.0, 1.0, 1.0],
                         compositing="back_to_front")
    T = np.exp(n * np.log1p(-1e-9))
    assert np.all(np.abs(C - T) / T < 1e-6)


@pytest.mark.parametrize("kw, words", [
    ({"accumulation_bits": 33}, "accumulation_bits"),
    ({"accumulation_bits": -1}, "accumulation_bits"),
    ({"rounding": "up"}, "rounding"),
    ({"compositing": "sideways"}, "compositing"),
])
def test_composite_rejects_bad_options(kw, words):
    with pytest.raises(OptionError, match=words):
        rcq.composite(np.zeros((1, 2, 3)), np.zeros((1, 2)), **kw)


def test_composite_rejects_bad_arrays():
    with pytest.raises(OptionError, match="alphas"):
        rcq.composite(None, np.array([[0.5, 1.5]]))
    with pytest.raises(OptionError, match="colors"):
        rcq.composite(np.zeros((1, 3, 3)), np.zeros((1, 2)))
    with pytest.raises(OptionError, match="alphas"):
        rcq.composite(None, np.array([[np.nan]]))


def _fresh_python(code: str) -> str:
    """Run code in a new interpreter (no variant set yet); returns its stdout."""
    import os
    import subprocess
    import sys
    import tempfile

    env = {k: v for k, v in os.environ.items() if k != "RCQ_VARIANT"}
    # from a folder outside the checkout: `python -c` puts its folder first on sys.path, and the
    # checkout's rcq/ is not the installed package
    out = subprocess.run([sys.executable, "-c", code], cwd=tempfile.gettempdir(), env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_composite_before_any_variant_selects_the_default():
    out = _fresh_python(
        "import numpy as np, mitsuba as mi, rcq\n"
        "assert mi.variant() is None\n"
        "_, A = rcq.composite(np.ones((1, 1, 3)), [[3 / 256]], accumulation_bits=8, rounding='truncate')\n"
        "print(mi.variant(), A[0] * 256)\n")
    assert out.split() == ["llvm_ad_rgb", "3.0"]


def test_composite_refuses_a_scalar_variant():
    out = _fresh_python(
        "import numpy as np, mitsuba as mi, rcq\n"
        "mi.set_variant('scalar_rgb')\n"
        "try:\n"
        "    rcq.composite(np.ones((1, 1, 3)), [[0.5]])\n"
        "except rcq.BackendError as e:\n"
        "    print(e)\n")
    assert "needs a JIT variant" in out and "scalar_rgb" in out

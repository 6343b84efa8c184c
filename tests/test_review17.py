r"""A researcher's review of rcq's numerics called as a Python library, without a scene: compositing,
opacities, bit counts, transfer functions, with hard inputs (ties, saturation, thin fog, NumPy scalars).
Each test's docstring says what the user did, what happened before and what happens now, with numbers;
the expected values are derived there from the formulas, not from rcq's own twins."""

from __future__ import annotations

import numpy as np

import rcq


def test_composite_keeps_the_opacity_of_thin_fog():
    r"""A user composites one white sample of opacity 1e-9 front to back in float mode,
    ``rcq.composite(np.ones((1, 1, 3)), [[1e-9]])``. Before: C = 1.0e-9 but A = 0.0 (A was formed as
    1 - T from the float32 transmittance, which is exactly 1 there: an opacity below the colour it
    carries); 1000 samples of 1e-6 gave A = 9.9951e-4 off by 9.6e-6 relatively. Now A comes from the kernel's
    compensated optical depth in float64: A = 1 - (1 - a)^n, i.e. 1e-9 (a rounded to float32:
    9.99999972e-10) and 1 - (1 - 1e-6)^1000 = 9.995002e-4, each to 1e-6 relatively; C <= A to float32
    rounding (a premultiplied colour of at most 1)."""
    C, A = rcq.composite(np.ones((1, 1, 3)), [[1e-9]])
    a32 = float(np.float32(1e-9))
    assert abs(A[0] - a32) <= 1e-6 * a32, A
    assert np.all(C <= A[0] * (1 + 1e-6)), (C, A)

    n, a = 1000, float(np.float32(1e-6))
    C, A = rcq.composite(np.ones((1, n, 3)), np.full((1, n), 1e-6))
    expect = -np.expm1(n * np.log1p(-a))  # 1 - (1 - a)^n in float64
    assert abs(A[0] - expect) <= 1e-6 * expect, (A, expect)
    # with a background of 1: C + (1 - A) * 1 = (colour 1 everywhere) 1
    C, A = rcq.composite(np.ones((1, n, 3)), np.full((1, n), 1e-6), [1.0, 1.0, 1.0])
    assert np.all(np.abs(C - 1.0) < 1e-6), C

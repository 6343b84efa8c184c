"""The padding's adjoint (rcq.volume.lookup.fold_padding) against its float64 twin (fold_padding_ref) and
against Dr.Jit's own adjoint of the padding gather.

Tolerance: each pass adds at most 2 PAD + 1 = 7 float32 terms per output, so its rounding is below
7 * 2^-24 of the sum of their magnitudes; three nested passes, below 3 * 7 * 2^-24 = 1.3e-6 of the voxel's
magnitude sum, which is at most 343 max|p| (a corner of a grid with sides of 1 has 7^3 copies). Asserted:
|kernel - twin| <= 2e-6 * 343 * max|p|. Small integers are summed exactly: asserted equal bit for bit.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.volume.lookup import PAD, DataLookup, fold_padding, fold_padding_ref

SHAPES = [(1, 1, 1), (1, 2, 3), (2, 1, 5), (4, 5, 6), (7, 3, 1), (9, 8, 10)]


def _padded_size(res):
    X, Y, Z = res
    return (X + 2 * PAD) * (Y + 2 * PAD) * (Z + 2 * PAD)


@pytest.mark.parametrize("shape", SHAPES)
def test_fold_matches_its_twin_on_random_values(rng, shape):
    Z, Y, X = shape
    p = rng.normal(size=_padded_size((X, Y, Z))).astype(np.float32)
    got = np.array(fold_padding(mi.Float(p), (X, Y, Z)), np.float64)
    ref = fold_padding_ref(p, (X, Y, Z))
    assert got.shape == ref.shape
    assert np.abs(got - ref).max() <= 2e-6 * 343 * np.abs(p).max()


@pytest.mark.parametrize("shape", SHAPES)
def test_fold_of_small_integers_is_exact_and_counts_the_copies(shape):
    """Ones everywhere: each voxel receives exactly the number of its copies, a product of per-axis
    counts 1 (interior), 1 + PAD (a border), 1 + 2 PAD (an axis of length 1): derived, not read back."""
    Z, Y, X = shape
    got = np.array(fold_padding(dr.ones(mi.Float, _padded_size((X, Y, Z))), (X, Y, Z))).reshape(Z, Y, X)

    def counts(n):
        c = np.ones(n)
        c[0] += PAD
        c[-1] += PAD
        return c

    expected = counts(Z)[:, None, None] * counts(Y)[None, :, None] * counts(X)[None, None, :]
    assert np.array_equal(got, expected)
    ints = np.random.default_rng(2).integers(-3, 4, _padded_size((X, Y, Z))).astype(np.float32)
    assert np.array_equal(np.array(fold_padding(mi.Float(ints), (X, Y, Z)), np.float64),
                          fold_padding_ref(ints, (X, Y, Z)))


def test_fold_equals_the_gathers_own_adjoint(rng):
    """Dr.Jit's adjoint of the attached lookup's padding gather gives the same voxel gradients; a fold that
    forgets the far border's padding (count without the last PAD) is detected."""
    Z, Y, X = 4, 5, 6
    t = mi.Float(rng.normal(size=X * Y * Z).astype(np.float32))
    dr.enable_grad(t)
    lk = DataLookup.attached(t, (X, Y, Z))
    w = mi.Float(rng.normal(size=_padded_size((X, Y, Z))).astype(np.float32))
    dr.backward_from(dr.sum(lk.array * w))
    ad = np.array(dr.grad(t), np.float64)
    got = np.array(fold_padding(w, (X, Y, Z)), np.float64)
    assert np.abs(got - ad).max() <= 2e-6 * 343 * np.abs(np.array(w)).max()
    wn = np.array(w)
    wrong = fold_padding_ref(wn, (X, Y, Z)) - fold_padding_ref(_far_border_only(wn, (X, Y, Z)), (X, Y, Z))
    assert np.abs(wrong - ad).max() > 1e-2


def _far_border_only(p, res):
    """The padded values with everything but the padding beyond the far x border zeroed."""
    X, Y, Z = res
    a = np.zeros((Z + 2 * PAD, Y + 2 * PAD, X + 2 * PAD), np.float32)
    a[:, :, X + PAD:] = p.reshape(a.shape)[:, :, X + PAD:]
    return a.ravel()

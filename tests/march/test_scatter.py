"""Single scattering in physical mode: kernels and the volpath check."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.stats import agreement
from rcq.io.scene import load_scene
from rcq.march import scatter
from rcq.march.exact import optical_depth_exact
from rcq.optics import phase
from rcq.volume.grid import find_grid
from tests.conftest import grid_scene, scene_path


@pytest.mark.parametrize("g", [0.0, 0.3, -0.6, 0.9])
def test_hg_matches_mitsuba(rng, g):
    med = mi.load_dict({"type": "heterogeneous", "phase": {"type": "hg", "g": g},
                        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((2, 2, 2, 1), np.float32))}})
    wi = rng.normal(size=(500, 3))
    wo = rng.normal(size=(500, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    mei = dr.zeros(mi.MediumInteraction3f, 500)
    mei.wi = mi.Vector3f(*wi.T.astype(np.float32))
    theirs = np.array(med.phase_function().eval_pdf(mi.PhaseFunctionContext(None), mei,
                                                    mi.Vector3f(*wo.T.astype(np.float32)))[1])
    ours = np.array(phase.hg(mi.Float(np.sum(wi * wo, 1).astype(np.float32)), g))
    ref = phase.hg_ref(np.sum(wi * wo, 1), g)
    np.testing.assert_allclose(ours, theirs, rtol=1e-4)
    # float32 against float64: the denominator 1 + g^2 + 2 g cos is formed from terms up to
    # (1 + |g|)^2, each rounded (and cos itself to float32), so its relative error is at most
    # ~4 * 2^-24 (1 + |g|)^2 / denom, and p ~ denom^-1.5 takes 1.5 times that: near the forward
    # peak at g = 0.9 (denom ~ 0.01) this exceeds 1e-5 (a seed of an earlier fixed 1e-5 tolerance failed).
    c = np.sum(wi * wo, 1)
    denom = 1 + g * g + 2 * g * c
    bound = 1.5 * 4 * 2.0**-24 * (1 + abs(g)) ** 2 / denom + 1e-7
    assert np.all(np.abs(ours - ref) <= bound * ref), float(np.max(np.abs(ours - ref) / (bound * ref)))


def test_shadow_march_matches_exact_optical_depth(rng):
    data = rng.uniform(0, 1, (6, 7, 5)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data, scale=1.5)))
    x = rng.uniform(-0.9, 0.9, (2000, 3))
    w = rng.normal(size=(2000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    M = mi.Transform4f(grid.to_local.astype(np.float32).tolist())
    dt = grid.voxel_length / 16
    T = np.array(scatter.shadow_transmittance(grid, mi.Point3f(*x.T.astype(np.float32)),
                                              mi.Vector3f(*w.T.astype(np.float32)), mi.Float(np.inf),
                                              mi.Float(dt), M))
    T_exact = np.exp(-optical_depth_exact(grid, x, w))
    # Midpoint rule at h/16 on a piecewise cubic: error O(dt^2 |sigma''|) per
    # unit length, plus float32 positions: 1e-3 is a loose bound.
    assert np.abs(T - T_exact).max() < 1e-3
    assert np.abs(T - T_exact).mean() < 1e-4


# 12 (20 before session 34): the planted faults are still found there (isotropic for HG g = 0.3: p(image mean)
# 4.3e-13, max|t| 61 over 125 values at 12^2), the right phase function agrees (max|t| 2.38)
RES = 12


@pytest.fixture(scope="module")
def volpath_single():
    scene = load_scene(scene_path("scatter.xml"), res=RES, max_depth=2)
    return scene, render_batches(scene, scene.integrator(), batches=8, spp=128, seed0=500)


def _raycast(scene, f=8.0):
    integ = mi.load_dict({"type": "raycast", "samples_per_voxel": f, "termination": 0.0})
    return render_batches(scene, integ, batches=4, spp=32, seed0=0)


def _floor(vp, scene):
    # Where volpath's rare scattering events never happened in a pixel, its
    # sample variance is 0 but its true variance is not: floor the standard
    # error at the most one sample can move the pixel's mean.
    from rcq.analysis.compare import sample_bound

    grid = find_grid(scene)
    return sample_bound(scene, grid) / (vp.shape[0] * 128)


# slow tier (session 34; its kernel's compile, 27.8 s cold): the default run keeps raycast's single scattering (a sun,
# HG g = 0.3, albedo 0.8) against volpath at max_depth 2 in
# tests/test_review121.py::test_compare_takes_the_scenes_volpath_hide_emitters (rcq compare's agreement)
@pytest.mark.slow
def test_single_scattering_agrees_with_volpath_max_depth_2(volpath_single):
    scene, vp = volpath_single
    verdict, _ = agreement(_raycast(scene), vp, alpha=0.001, floor=_floor(vp, scene))
    print(verdict)
    assert verdict.passed, str(verdict)
    assert vp.mean() > 0.005  # there is scattered light to compare


# slow tier (session 34; its own kernel, 23.5 s cold): the default run keeps the phase function checked in
# tests/march/test_scatter.py::test_hg_matches_mitsuba and the agreement's power in ::test_missing_shadow_is_detected
@pytest.mark.slow
def test_wrong_phase_function_is_detected(volpath_single, monkeypatch):
    # Deliberately wrong: isotropic instead of the scene's HG g = 0.3.
    scene, vp = volpath_single
    monkeypatch.setattr(scatter, "hg", lambda cos_theta, g: phase.INV_4PI + 0.0 * cos_theta)
    verdict, _ = agreement(_raycast(scene), vp, alpha=0.001, floor=_floor(vp, scene))
    print(verdict)
    assert not verdict.passed, str(verdict)


def test_missing_shadow_is_detected(volpath_single, monkeypatch):
    scene, vp = volpath_single
    monkeypatch.setattr(scatter, "shadow_transmittance", lambda *a: mi.Float(1.0))
    verdict, _ = agreement(_raycast(scene), vp, alpha=0.001, floor=_floor(vp, scene))
    print(verdict)
    assert not verdict.passed, str(verdict)

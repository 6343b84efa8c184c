r"""review252: a large grid's shadow adjoint keeps the packed corner array (issue 17, goal 3 with single scattering).

A user differentiates a scattering medium of 128^3 voxels (physical mode, albedo 0.6, a sun; sigma_t.data asked,
``benchmarks/review252_grad.py --n 128``: the blob of ``grad_albedo_cost.py``, 64^2 at 4 spp). review245's shadow
shares (:class:`rcq.march.adjoint.ShadowShares`) write each shadow segment's eight corner terms as one packet into a
cell-major array of 8 floats a padded voxel, one copy per thread; past ``PACKED_BUDGET`` (64 MiB: 1 M padded voxels
on 2 threads, a 100^3 grid) they fell back to eight scalar atomic scatter-adds a segment, as costly as AD's: the
gradient cost 14.7 forward renders (the replay's kernel 17-22 s against 1.9 s with the shadow adjoint detached),
against 3.1-4.0 at 24^3; at 256^3 17.8. Now the shares take their own budget
(:data:`rcq.march.adjoint.SHADOW_PACKED_BUDGET`, 2 GiB; the 130^3 padded grid's array is 141 MB on 2 threads, the
258^3 one's 1.10 GB): 4.2 and 4.2 forward renders (BENCHMARKS.md, "review252": alternated in one process, load
8-12).

The tests stand a small grid in for the large one by setting ``PACKED_BUDGET`` to 0 (the camera rays' rule, which
the large grid passed): (1) the shares are then packed (they were not before: the switch None, the code before,
falls back) and the shadow adjoint alone equals AD's per voxel within review245's derived rounding bound
(tests/test_review245.py's module docstring: both paths add the same terms, in another order and rounding); (2) a
planted error (a corner dropped) breaks that bound; (3) review188's two scattering media's gradient is within
review188's 2e-4 of the float64 twin's central differences (the twin shares no kernel code) with the packet taken,
and the planted corner drop fails it; (4) the new budget itself is a limit: 0 falls back to the scalar scatter-adds.
"""

from __future__ import annotations

import pytest

import rcq.march.adjoint as adjoint_module
from tests import test_review245 as r245

pytestmark = r245.pytestmark


def _recording(monkeypatch):
    """A list that receives each ShadowShares' ``packed`` (the packet array taken) as it is made."""
    made = []
    real = adjoint_module.ShadowShares.__init__

    def init(self, *args):
        real(self, *args)
        made.append(self.packed)

    monkeypatch.setattr(adjoint_module.ShadowShares, "__init__", init)
    return made


@pytest.mark.parametrize("case", ["sun", "sky"])
def test_a_grid_past_the_camera_budget_keeps_the_packet_within_the_bound(case, monkeypatch):
    """PACKED_BUDGET 0 (a grid past the camera rays' budget): the shares are packed, and per voxel within review245's
    bound of AD's shadow adjoint (the test asserts max |g| > 0 and the explicit path traced)."""
    monkeypatch.setattr(adjoint_module, "PACKED_BUDGET", 0)
    made = _recording(monkeypatch)
    r245.test_the_shadow_shares_are_ads_terms_within_their_rounding(case, monkeypatch)
    assert made and all(made)


def test_the_code_before_fell_back_to_scalar_scatter_adds(monkeypatch):
    """SHADOW_PACKED_BUDGET None (the code before): the same grid's shares go by scalar scatter-adds (what cost the
    128^3 grid 14.7 forward renders)."""
    monkeypatch.setattr(adjoint_module, "PACKED_BUDGET", 0)
    monkeypatch.setattr(adjoint_module, "SHADOW_PACKED_BUDGET", None)
    made = _recording(monkeypatch)
    r245._shadow_gradient("sun")
    assert made and not any(made)


def test_the_shadow_budget_is_a_limit(monkeypatch):
    """SHADOW_PACKED_BUDGET 0 with the camera's budget as shipped: the shares fall back (the budget read, not
    ``PACKED_BUDGET``), within the same bound of AD's."""
    monkeypatch.setattr(adjoint_module, "SHADOW_PACKED_BUDGET", 0)
    made = _recording(monkeypatch)
    r245.test_the_shadow_shares_are_ads_terms_within_their_rounding("sun", monkeypatch)
    assert made and not any(made)


# slow: [two media] (its own bound, 4 gradients of the two media: 31 s loaded); the same packet's dropped corner in the
# two media is seen by test_two_media_match_the_float64_twin_with_the_packet (more than 2e-4 off the twin, [B]; [A]
# slow, session 34),
# the bound's sight of it by [sun] here and by test_review245::test_a_planted_error_breaks_the_bound[two media-...]
@pytest.mark.parametrize("case", ["sun", pytest.param("two media", marks=pytest.mark.slow)])
def test_a_planted_error_breaks_the_bound_with_the_packet(case, monkeypatch):
    """With the packet taken past PACKED_BUDGET, corner 3 of every cell dropped: some voxel exceeds the bound."""
    monkeypatch.setattr(adjoint_module, "PACKED_BUDGET", 0)
    made = _recording(monkeypatch)
    r245.test_a_planted_error_breaks_the_bound(case, "a corner dropped", monkeypatch)
    assert made and all(made)


# slow tier (session 34): the default run keeps the two media's gradient with the packet against the float64 twin, and
# the dropped corner's miss, in tests/test_review252.py::test_two_media_match_the_float64_twin_with_the_packet[B] (the
# same scene, renders and checks: medium B's data in place of A's)
@pytest.mark.parametrize("which", [pytest.param("A", marks=pytest.mark.slow), "B"])
def test_two_media_match_the_float64_twin_with_the_packet(which, monkeypatch):
    """review188's two media past PACKED_BUDGET, the packet taken: each medium's data gradient along a random
    direction within 2e-4 of the float64 twin's central difference; a corner dropped is more than 2e-4 off."""
    monkeypatch.setattr(adjoint_module, "PACKED_BUDGET", 0)
    made = _recording(monkeypatch)
    r245.test_two_scattering_media_match_the_float64_twin(which, monkeypatch)
    assert made and all(made)

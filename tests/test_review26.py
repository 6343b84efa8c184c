"""Review 26: long work (sweeps, studies, turntables, resumed runs) on a user's own scenes and folders."""

from __future__ import annotations

import math


def test_time_to_rmse_interpolates_between_neighbouring_settings_not_neighbouring_times():
    """``rcq compare`` on a small user scene: raycast's rows f = 0.5, 1, 2, 4 timed 0.0021, 0.0035, 0.0019,
    0.0030 s (small images: the timings are noise) with RMSE 4.3e-5, 2.9e-5, 4.3e-6, 8.3e-7. Before, the
    points were sorted by seconds and the time to RMSE 3.5e-5 interpolated between f = 0.5 and f = 4, which
    are neighbours only in time: 0.00214 s "interpolated", more than f = 2's 0.0019 s, measured below the
    target. Now the points go in the order of f (as the speed against error chart draws them): between
    f = 0.5 and f = 1, 0.00274 s, capped by the least measured time that reaches the target: 0.0019 s,
    "measured". Times that rise with f (0.0019, 0.0024, 0.0030, 0.0042): 1e-5 between f = 1 and 2, 0.00272 s,
    as before. f = 1 timed after f = 2 (0.0019, 0.0031, 0.0030, 0.0042): before, 1e-5 was interpolated
    between f = 0.5 and f = 2, 0.00254 s; now between f = 1 and 2 (0.00305), capped at f = 2's 0.0030 s."""
    from rcq.analysis.compare import time_to_reach

    errors = [4.3e-5, 2.9e-5, 4.3e-6, 8.3e-7]
    rates = [0.5, 1, 2, 4]
    noisy = list(zip([0.0021, 0.0035, 0.0019, 0.0030], errors, strict=True))
    s, how = time_to_reach(noisy, 3.5e-5, rates=rates, monte_carlo=False)
    assert (s, how) == (0.0019, "measured"), (s, how)
    rising = list(zip([0.0019, 0.0024, 0.0030, 0.0042], errors, strict=True))
    s, how = time_to_reach(rising, 1e-5, rates=rates, monte_carlo=False)
    w = math.log(1e-5 / 2.9e-5) / math.log(4.3e-6 / 2.9e-5)  # between f = 1 and f = 2, the curve's crossing
    assert how == "interpolated" and abs(s - 0.0024 * (0.0030 / 0.0024) ** w) < 1e-12, (s, how)
    # a time-sorted order that differs from the rates' (f = 2 timed before f = 1): still f = 1 to f = 2
    swapped = list(zip([0.0019, 0.0031, 0.0030, 0.0042], errors, strict=True))
    s, how = time_to_reach(swapped, 1e-5, rates=rates, monte_carlo=False)
    assert how == "measured" and s == 0.0030, (s, how)  # interpolation 0.00305 is above f = 2's measured 0.0030

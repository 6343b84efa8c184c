r"""How a ray's interval is cut into segments, written once for every march.

The interval :math:`[t_0, t_1]` is cut at :math:`t_0 - o + j\,\Delta t`
(:math:`j = 1, 2, \dots`) into :math:`n = \lceil r\,(1 - 2^{-20})\rceil`,
:math:`r = (t_1 - t_0 + o)/\Delta t`, segments (an r within :math:`2^{-20} r` above an integer k gives k:
float32's rounding of an exact chord of whole steps, :data:`COUNT_SLACK`): segment j spans

.. math::

    s_j = \min(\max(t_0 - o + j\,\Delta t,\ t_0),\ e_j), \qquad
    e_j = \begin{cases} t_1 & j = n - 1 \\ \min(t_0 - o + (j+1)\,\Delta t,\ t_1) & \text{else,}\end{cases}

so the segments tile the interval, every one but the first and the last is
:math:`\Delta t` long, the first is :math:`\Delta t - o` long (the jitter
offset :math:`o \in [0, \Delta t)`; 0 without jitter) and the last ends
exactly at :math:`t_1` (at most :math:`\Delta t` long, or :math:`2^{-20} r\,\Delta t` more where the slack took
a sliver into it). (The clamp to :math:`e_j` matters only in float32, where a last start
:math:`t_0 + j\,\Delta t` can round past :math:`t_1`: such a segment has length 0.) A segment is sampled at
its midpoint.

The camera march, the shadow march and the float64 twin all call these
functions, with Dr.Jit arrays (``xp=dr``) or NumPy float64 arrays
(``xp=NUMPY``), so that they cut rays the same way; the layout itself is
checked against hand-computed cases in ``tests/march/test_segments.py``.
"""

from __future__ import annotations

from types import SimpleNamespace

import drjit as dr
import numpy as np

from rcq.optics.clamp import max_of, min_of

#: NumPy under the names Dr.Jit uses (float64, plain multiply-add).
NUMPY = SimpleNamespace(maximum=np.maximum, minimum=np.minimum, select=np.where, ceil=np.ceil,
                        fma=lambda a, b, c: a * b + c)


#: (review316) the relative slack of :func:`count`: a ratio :math:`r = (t_1 - t_0 + o)/\Delta t` that lies within
#: :math:`r\,2^{-20}` above an integer k counts k segments, not k + 1, the last then up to that much longer than
#: :math:`\Delta t` (it ends at :math:`t_1` whatever n is: the segments tile the interval either way). The kernel's
#: r is that of the ray it is given, whose direction is the CPU's float32 normalisation: Dr.Jit's FastMath
#: ``dr.rsqrt`` (an estimate and a Newton step) leaves :math:`|d|` up to 3.6 ulps (2^-24) from 1 here (AMD
#: Zen 3, 200000 random vectors), a head-on d = (0, 0, -1) comes out as (0, 0, -0.99999994) under Intel's AVX2
#: rsqrt (review300) and as (0, 0, -1) on AVX-512 and on Zen 3, and every t runs as much long. With :math:`t_1 - t_0`
#: rounded to float32 (1 ulp), :math:`\Delta t = h/f` (1 ulp) and the division (1 ulp), r lies within about
#: 7 ulps, :math:`7 \cdot 2^{-24} r`, of the ideal ray's; 2^-20 is 16 ulps: twice that. A chord of whole steps
#: (N whole voxels head-on at f = 0.5, N even: r = N/2) then counts N/2 on any CPU, where before an ulp long
#: ray took a sliver of a segment more, weighed as a whole voxel without opacity correction (review300: 0.7^5
#: against 0.7^4). The slack stays under :func:`rcq.march.skip.visit_range`'s margin 1e-6 |x| + 0.01, so the
#: skipper's segment bounds still cover the longer last segment. 0: the count as before review316.
COUNT_SLACK = 2.0**-20


def count(t0, t1, dt, offset=0.0, xp=dr):
    r"""n, the number of segments of ``[t0, t1]`` (0 where ``t1 <= t0`` is the caller's to mask):
    :math:`\lceil r (1 - 2^{-20})\rceil`, :math:`r = (t_1 - t_0 + o)/\Delta t` (:data:`COUNT_SLACK`)."""
    r = (t1 - t0 + offset) / dt
    return xp.ceil(r * (1.0 - COUNT_SLACK)) if COUNT_SLACK else xp.ceil(r)


def bounds(j, t0, t1, dt, n, offset=0.0, xp=dr):
    r"""``(s, e)``: the start and end of segment j (a float array).

    With Dr.Jit (``xp=dr``) the minimum and maximum are :mod:`rcq.optics.clamp`'s single selects, the same
    bits as ``dr.minimum`` / ``dr.maximum`` here: every operand is finite, :math:`t_0 - o + (j+1)\,\Delta t`
    is positive (:math:`o < \Delta t`), and the maximum's bound :math:`t_0` meets a zero of the other sign
    only where :math:`t_0 = -0` (then s is -0 for +0: the same length and midpoint)."""
    lo, hi = (max_of, min_of) if xp is dr else (xp.maximum, xp.minimum)
    e = xp.select(j + 1.0 >= n, t1, hi(xp.fma(j + 1.0, dt, t0) - offset, t1))
    # The start is clamped to the end: in float32 the last segment's t0 + j dt can round past t1 (review36:
    # 42 of 2 M random intervals, lengths down to -2.4e-7), and a negative length would give a negative
    # corrected opacity.
    s = hi(lo(xp.fma(j, dt, t0) - offset, t0), e)
    return s, e

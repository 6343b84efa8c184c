"""Channels of many entries written into one flat array, one kernel for all of them.

``dr.scatter`` into a target that already has a pending scatter evaluates that scatter first (Dr.Jit 1.5): a
loop of four scatters, one per channel, into one array ran four kernels, and each kernel computed again the
expression of every channel it wrote, the whole pre-integration walk or the classification and shading of every
voxel. One scatter of a ``Vector4f`` writes channel c of entry i at ``4 i + c`` in one kernel, which computes
each expression once (review220: a 32^2 pre-integration table was four kernels of about 3200, 3200, 3200 and 1000
operations, now one).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: (review220) :func:`scatter_channels` writes the channels in one scatter of a ``Vector4f``: one kernel, each
#: channel's expression computed once. False: one scatter per channel (the code before): a kernel per channel,
#: each computing the channels' common work again. The same values either way (tests/test_review220.py).
ONE_SCATTER = True


def scatter_channels(flat, channels, index):
    """Write the 4 ``channels`` (arrays) into ``flat`` at ``4 index + c``: the layout of four channels per
    entry. A channel ``None`` is one ``flat`` holds 0 in already (``dr.zeros``): the one scatter writes 0 there,
    the per-channel path leaves it."""
    if len(channels) != 4:
        raise ValueError(f"scatter_channels: 4 channels per entry (got {len(channels)})")
    if ONE_SCATTER:
        dr.scatter(flat, mi.Vector4f(*(0.0 if v is None else v for v in channels)), index)
        return
    for c, val in enumerate(channels):
        if val is not None:
            dr.scatter(flat, val, index * 4 + c)

"""The share of a physical-mode replay's samples in :data:`rcq.march.adjoint.ZERO_BLOCKS_NO_GATHER`'s flagged blocks.

The MNI scan with ``tf=none`` at ``--res`` (256 by default): one gradient whose replay counts, per sample, whether
:class:`rcq.march.adjoint.ZeroBlockCells` finds it in a flagged block (a scatter-add into two counters; timing
meaningless). review305's bound for the saving is the gathers' share of the replay (~0.40) times this share.

    python benchmarks/review330_share.py [--res 256]
"""

from __future__ import annotations

import argparse

from common import add_variant, gradient_timers
from review305_grad import cases


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=256)
    add_variant(ap)
    args = ap.parse_args(argv)

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.march.adjoint as adjoint

    rcq.set_variant(args.variant)
    from rcq.analysis import fit

    counter = dr.zeros(mi.Float, 2)  # (float counts: exact below 2^24 samples)
    real = adjoint.ZeroBlockCells.cell

    def cell(self, p):
        out = real(self, p)
        dr.scatter_reduce(dr.ReduceOp.Add, counter, mi.Float(1.0), dr.select(self.zero(p), mi.UInt32(1), 0),
                          mode=dr.ReduceMode.Local)
        return out

    adjoint.ZeroBlockCells.cell = cell
    for name, make in cases(args.res):
        if name != "mni tf=none":
            continue
        scene = make()
        _, grad = gradient_timers(scene, [fit.find_key(mi.traverse(scene), "sigma_t.data")])
        grad()
        c = np.array(counter, np.float64)
        print(f"{name} at {args.res}^2: {c.sum():.0f} replayed samples, {c[1] / c.sum():.4f} in flagged blocks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

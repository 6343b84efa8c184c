"""Figures a person would rather look at than read (matplotlib, Agg)."""

from __future__ import annotations

import itertools

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def contact_sheet(result, images: dict, path: str) -> None:
    """All images of a sweep: columns = first parameter, rows = the others.

    Beneath each row of images, its differences to the previous column
    (scaled x32, so that 1/255 shows as 1/8 of white).
    """
    from .. import io

    plt = _plt()
    first_name, first_vals = result.params[0]
    others = result.params[1:]
    rows = list(itertools.product(*(v for _, v in others))) or [()]
    by_values = {tuple(r["config"][n] for n, _ in result.params): r for r in result.records}
    ncol, nrow = len(first_vals), 2 * len(rows)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.2 * ncol, 2.3 * nrow), squeeze=False)
    for ri, rest in enumerate(rows):
        for ci, fv in enumerate(first_vals):
            values = (fv,) + tuple(rest)
            rec = by_values[values]
            ax = axes[2 * ri, ci]
            ax.imshow(io.srgb8(images[values]))
            label = f"{first_name}={fv}"
            if rest:
                label += "\n" + ", ".join(f"{n}={v}" for (n, _), v in zip(others, rest, strict=True))
            ax.set_title(f"{label}\n{rec['seconds']:.3f} s", fontsize=7)
            dax = axes[2 * ri + 1, ci]
            if ci > 0:
                prev = (first_vals[ci - 1],) + tuple(rest)
                d = np.abs(images[values][..., :3].astype(np.float64) - images[prev][..., :3])
                dax.imshow(np.clip(d.max(axis=-1) * 32, 0, 1), cmap="magma", vmin=0, vmax=1)
                dax.set_title(f"|diff| max {d.max():.3g}", fontsize=7)
            for a in (ax, dax):
                a.set_xticks([])
                a.set_yticks([])
            if ci == 0:
                dax.axis("off")
    fig.tight_layout()
    with io.atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)

"""review169: a review of review165's, review164's and review161's merges (raycast's prepared plans, the fixed-point
warning, medium keys, extent's refined mesh hits).

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import gc

import mitsuba as mi
import numpy as np


def _neighbours_by_hand(faces, verts):
    """The face across the edge opposite each vertex of each face (the face itself where none), by looking at every
    other face for the two other corners' positions (a twin of rcq.march.extent.mesh_neighbours that shares none of
    its code: no sort, no np.unique)."""
    pos = [tuple(np.float32(c) for c in v) for v in verts]
    out = []
    for i, f in enumerate(faces):
        for k in range(3):
            edge = {pos[f[(k + 1) % 3]], pos[f[(k + 2) % 3]]}
            across = [j for j, g in enumerate(faces) if j != i and edge <= {pos[x] for x in g}]
            out.append(across[0] if across else i)
    return out


def test_a_second_mesh_of_the_same_size_gets_its_own_neighbours(tmp_path):
    """A user renders obj meshes one after another (``mi.load_dict({'type': 'obj', ...})``, the one before freed):
    a quad split along its diagonal 1-2, then a pair of triangles sharing 0-1, 4 vertices and 2 faces each.
    review161's ``mesh_neighbours`` kept each mesh's neighbours by its buffers' Dr.Jit variable indices, and
    Dr.Jit gives a freed variable's index to the next one: the second mesh's buffers were (26, 27) as the first's,
    and it was given the first's neighbours ([1 0 0 1 0 1] for its own [0 0 1 1 1 0]) in every round, so that a hit
    outside its triangle was looked up in a face not beside it. Now each entry holds the buffers it was made from
    (their indices are not handed on while it is kept): each mesh its own."""
    from rcq.march import extent

    verts = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    meshes = {"quad": [[0, 1, 2], [1, 3, 2]], "fan": [[0, 1, 2], [0, 1, 3]]}
    own = {"quad": [1, 0, 0, 1, 0, 1], "fan": [0, 0, 1, 1, 1, 0]}
    for name, faces in meshes.items():
        assert _neighbours_by_hand(faces, verts) == own[name]
        (tmp_path / f"{name}.obj").write_text("".join(f"v {x} {y} {z}\n" for x, y, z in verts)
                                              + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    wrong = []
    for _ in range(3):
        for name in meshes:
            m = mi.load_dict({"type": "obj", "filename": str(tmp_path / f"{name}.obj")})
            got = [int(x) for x in np.array(extent.mesh_neighbours(m))]
            if got != own[name]:
                wrong.append((name, got))
            del m
            gc.collect()
    assert not wrong, f"meshes given another's neighbours: {wrong}"


def test_a_stored_opacity_that_rounds_up_is_not_said_to_vanish():
    """A user renders a thin fog (TF opacity 0.003 per voxel length) with ``order='pre'``, ``storage_bits=8`` and
    ``accumulation_bits=8`` at samples_per_voxel=2. The classified grid stores round(0.003 * 255) / 255 = 1/255 =
    0.0039216, so each step's opacity is a' = 1 - (1 - 1/255)^(1/2) = 0.0019627, above the 8-bit buffer's half
    LSB 2^-9 = 0.0019531: code 1, and the image is not the background (its largest value 0.0625, 16 steps of
    1/256). review165's warning took a' of the TF's own 0.003 (0.0015009, code 0) and said 'every opacity of the
    transfer function rounds to 0 ... the volume adds nothing to the image (the background alone)'. Now it takes
    the stored opacity where the classified grid is stored in fixed point: nothing is said. Without storage_bits
    (float classified grid) the same fog is still said to vanish, and renders 0."""
    from tests.test_review165 import _cube, _render_said

    top, said = _render_said(_cube(0.003, order="pre", storage_bits=8, accumulation_bits=8, samples_per_voxel=2.0))
    assert top > 0.0
    assert said == [], said
    top, said = _render_said(_cube(0.003, order="pre", accumulation_bits=8, samples_per_voxel=2.0))
    assert top == 0.0
    assert len(said) == 1 and "every opacity of the transfer function rounds to 0" in said[0], said

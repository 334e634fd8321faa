"""The device's node layout: the binary BVH collapsed into 8-wide nodes (:func:`collapse`,
called by :class:`~clcache.accel.accel.Accel`).

Why: on the CPU device each work-item traces one ray with scalar control flow, so the
traversal's cost is mostly its loop iterations and their unpredictable branches. A node
holding eight children's boxes is tested with one set of float8 operations (one AVX
register a row) and divides the tree's depth by about three (Embree's CPU layout is 8-wide
for the same reason); against 4-wide nodes a ray visits fewer nodes and takes less time
(docs/PERF.md: Traversal). The binary BVH of :mod:`clcache.accel.bvh` stays the builder's
product; this module only regroups it: each wide node takes a binary interior node and
repeatedly opens its interior child of largest surface area (the child most likely to be
entered) until it has NODE_WIDTH children or none left to open, as in Wald et al. 2008,
"Getting rid of packets".

Layout (read by cl/accel/traverse.h): NODE_ROWS float8 per node. Rows 0-2: the children's
box minima x, y, z; rows 3-5: maxima; row 6: child references (int bits), row 7: counts
(int bits). A count >= 0 is a leaf of that many triangles starting at slot ``ref``; count -1
is an interior node ``ref``. Unused lanes hold an empty box (+inf, -inf), which no ray enters.
Node 0 is the root; nodes are numbered breadth-first.
"""

from __future__ import annotations

import numpy as np

from ..core.layouts import NODE_ROWS, NODE_WIDTH


def collapse(nodes: np.ndarray) -> tuple[np.ndarray, int]:
    """(wide nodes as float32 (M * NODE_ROWS, NODE_WIDTH), levels) from ``NODE_DTYPE`` binary nodes."""
    a, b = nodes["a"].astype(np.int64), nodes["b"]
    interior = b < 0
    box = np.empty((len(nodes) + 1, 6), np.float32)  # lo, hi per node; the last an empty box
    box[:-1, :3], box[:-1, 3:] = nodes["lo"], nodes["hi"]
    box[-1, :3], box[-1, 3:] = np.inf, -np.inf
    ext = np.maximum(box[:-1, 3:].astype(np.float64) - box[:-1, :3], 0.0)
    area = ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0]

    def openable(ids):
        """The surface area of each child in ``ids`` that is an interior node, else -1."""
        safe = np.maximum(ids, 0)
        return np.where((ids >= 0) & interior[safe], area[safe], -1.0)

    if interior[0]:
        groups = [np.array([[a[0], a[0] + 1] + [-1] * (NODE_WIDTH - 2)])]
    else:  # the whole tree is one leaf: a root with that leaf as its only child
        groups = [np.array([[0] + [-1] * (NODE_WIDTH - 1)])]
    while True:
        c = groups[-1]
        ar = openable(c)  # kept up to date: only the two lanes an opening writes change
        for col in range(2, NODE_WIDTH):
            j = ar.argmax(axis=1)
            ok = np.flatnonzero(ar[np.arange(len(c)), j] >= 0)
            j = j[ok]
            left = a[c[ok, j]]
            c[ok, j], c[ok, col] = left, left + 1
            ar[ok, j], ar[ok, col] = openable(left), openable(left + 1)
        inner = ar >= 0  # the interior children left: the next level's nodes
        if not inner.any():
            break
        nxt = a[c[inner]]
        groups.append(np.stack([nxt, nxt + 1] + [np.full_like(nxt, -1)] * (NODE_WIDTH - 2), 1))

    counts = np.array([len(g) for g in groups])
    base = np.concatenate([[0], np.cumsum(counts)])
    out = np.empty((base[-1], NODE_ROWS, NODE_WIDTH), np.float32)
    for level, c in enumerate(groups):
        used = c >= 0
        safe = np.maximum(c, 0)
        inner = used & interior[safe]
        blk = out[base[level]:base[level + 1]]
        # one gather of six floats a lane; unused lanes read the empty box
        blk[:, :6] = box[np.where(used, c, len(nodes))].transpose(0, 2, 1)
        ref = np.where(used, a[safe], 0)
        # interior children are the next level's nodes, numbered in row-major order
        ref[inner] = base[level + 1] + np.arange(int(inner.sum()))
        cnt = np.where(inner, -1, np.where(used, b[safe], 0))
        blk[:, 6] = ref.astype(np.int32).view(np.float32)
        blk[:, 7] = cnt.astype(np.int32).view(np.float32)
    return out.reshape(-1, NODE_WIDTH), len(groups)

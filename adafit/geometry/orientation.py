"""Consistent outward orientation of unoriented normals.

``exterior``: a voxel flood fill from outside the bounding box tells, for most points, which side
of the surface is outside; a sign propagation over the kNN graph (iterated conditional modes)
carries that to the points where the test is ambiguous (thin parts, open boundaries) and keeps
neighbours consistent. Works per connected component, on noisy clouds and on open surfaces
(where the flood fill leaks inside and propagation does more of the work).
``mst``: the classic minimum-spanning-tree propagation (Hoppe 1992), rooted per component at its
extreme point. ``reference``: flip to agree with given normals (the papers' protocol with GT).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree


class Orientation(NamedTuple):
    """Result of :func:`orient_normals`.

    normals : (n, 3) oriented unit normals
    confidence : (n,) in [0, 1], how clearly the exterior test decided each point (1 for ``reference``)
    """

    normals: np.ndarray
    confidence: np.ndarray


def orient_to_reference(normals: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Flip each of (n, 3) ``normals`` to have a non-negative dot product with ``reference`` (n, 3)."""
    s = np.sign((normals * reference).sum(1))
    s[s == 0] = 1
    return normals * s[:, None]


def knn_graph(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric kNN edges (i, j), i < j, of an (n, 3) cloud: two (e,) int arrays."""
    _, idx = cKDTree(points).query(points, k=k + 1, workers=-1)
    i = np.repeat(np.arange(len(points)), k)
    j = idx[:, 1:].ravel()
    a, b = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(a.astype(np.int64) * len(points) + b)
    return key // len(points), key % len(points)


def exterior_votes(points: np.ndarray, normals: np.ndarray, *, voxel: float | None = None, max_grid: int = 192) -> np.ndarray:
    """Per point, in [-1, 1]: +1 if probes along +n land outside and along -n inside, -1 the reverse.

    points, normals : (n, 3). The outside is the empty space connected to the bounding box's border
    on a voxel grid of size ``voxel`` (default: 2.5 times the mean 8-NN spacing).
    """
    lo, hi = points.min(0), points.max(0)
    if voxel is None:
        d, _ = cKDTree(points).query(points[:: max(1, len(points) // 5000)], k=9)
        voxel = 2.5 * float(d[:, -1].mean())
    voxel = max(voxel, float((hi - lo).max()) / (max_grid - 6))
    origin = lo - 3 * voxel
    shape = np.ceil((hi - lo) / voxel).astype(int) + 7
    occ = np.zeros(shape, dtype=bool)
    ijk = np.floor((points - origin) / voxel).astype(int)
    occ[tuple(ijk.T)] = True
    occ = ndimage.binary_dilation(occ, iterations=1)
    labels, _ = ndimage.label(~occ)
    outside = labels == labels[0, 0, 0]
    inside = ~occ & ~outside
    state = np.where(outside, 1, np.where(inside, -1, 0)).astype(np.int8)

    def look(q):
        c = np.floor((q - origin) / voxel).astype(int)
        c = np.clip(c, 0, np.array(shape) - 1)
        return state[tuple(c.T)].astype(np.float64)

    # the nearest probe pair that tells the two sides apart decides; farther probes may cross other parts
    votes = np.zeros(len(points))
    steps = (1.5, 2.5, 4.0)
    for t in steps:
        v = (look(points + t * voxel * normals) - look(points - t * voxel * normals)) / 2
        votes = np.where(votes == 0, v, votes)
    return votes


def _propagate(points, normals, signs, votes, k, iterations, vote_weight):
    i, j = knn_graph(points, k)
    dots = (normals[i] * normals[j]).sum(1)
    n = len(points)
    a = sparse.coo_matrix((np.concatenate([dots, dots]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n)).tocsr()
    s = signs.astype(np.float64).copy()
    for _ in range(iterations):
        field = a @ s + vote_weight * votes * k
        new = np.where(field > 1e-9, 1.0, np.where(field < -1e-9, -1.0, s))
        if np.array_equal(new, s):
            break
        s = new
    return s


def orient_mst(points: np.ndarray, normals: np.ndarray, *, k: int = 10) -> np.ndarray:
    """Hoppe's MST propagation over the kNN graph with weights 1 - |n_i . n_j|; each connected
    component is rooted at its point of largest x, whose normal is made to point to +x."""
    n = len(points)
    if n < 2:
        return normals.copy()
    i, j = knn_graph(points, min(k, n - 1))
    w = 1.0 - np.abs((normals[i] * normals[j]).sum(1)) + 1e-6
    g = sparse.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    tree = minimum_spanning_tree(g)
    tree = tree + tree.T
    ncomp, comp = connected_components(tree, directed=False)
    out = normals.copy()
    for c in range(ncomp):
        members = np.flatnonzero(comp == c)
        root = members[np.argmax(points[members, 0])]
        if out[root, 0] < 0:
            out[root] *= -1
        order, pred = breadth_first_order(tree, root, directed=False)
        for v in order[1:]:
            if out[v] @ out[pred[v]] < 0:
                out[v] *= -1
    return out


def orient_normals(points: np.ndarray, normals: np.ndarray, *, method: str = "exterior", reference: np.ndarray | None = None,
                   k: int = 10, iterations: int = 50, vote_weight: float = 1.0) -> Orientation:
    """Outward-consistent normals for an (n, 3) cloud with (n, 3) unoriented unit normals.

    method : ``exterior`` (default), ``mst`` or ``reference`` (needs ``reference`` (n, 3)).
    """
    if method == "reference":
        if reference is None:
            raise ValueError("orient_normals: method 'reference' needs reference normals, got none")
        return Orientation(orient_to_reference(normals, reference), np.ones(len(points)))
    if method == "mst":
        return Orientation(orient_mst(points, normals, k=k), np.zeros(len(points)))
    if method != "exterior":
        raise ValueError(f"orient_normals: expected method 'exterior', 'mst' or 'reference', got {method!r}")
    votes = multiscale_exterior_votes(points, normals)
    signs = np.sign(votes)
    s = _propagate(points, normals, signs, votes, k, iterations, vote_weight)
    out = normals * s[:, None]
    undecided = s == 0
    if undecided.any():  # components that no exterior test reached (e.g. open sheets): MST within them
        out[undecided] = orient_mst(points[undecided], normals[undecided], k=min(k, max(1, int(undecided.sum()) - 1)))
    return Orientation(out, np.abs(votes))


def multiscale_exterior_votes(points: np.ndarray, normals: np.ndarray, factors=(1.5, 3.0)) -> np.ndarray:
    """Exterior votes on a fine grid where it decides, else on a coarser one (voxel = factor x spacing)."""
    d, _ = cKDTree(points).query(points[:: max(1, len(points) // 5000)], k=9)
    spacing = float(d[:, -1].mean())
    out = np.zeros(len(points))
    for f in factors:
        v = exterior_votes(points, normals, voxel=f * spacing)
        out = np.where(out == 0, v, out)
    return out

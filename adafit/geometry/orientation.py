"""Consistent outward orientation of unoriented normals.

``exterior``: a voxel flood fill from outside the bounding box tells, for most points, which side
of the surface is outside; a sign propagation over the kNN graph (iterated conditional modes)
carries that to the points where the test is ambiguous (thin parts, open boundaries) and keeps
neighbours consistent. Works per connected component, on noisy clouds and on open surfaces
(where the flood fill leaks inside and propagation does more of the work).
``mst``: the classic minimum-spanning-tree propagation (Hoppe 1992), each component then signed
by its outward flux. ``viewpoint``: toward a known sensor position (a scan's own), the sign of points
seen at grazing angles settled by their neighbours. ``up``: airborne lidar (terrain, roofs): normals with
positive z, near-vertical ones (walls) carried over from their up-oriented neighbours by an MST. ``reference``: flip to agree with given normals
(the papers' protocol with GT).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from adafit.geometry.knn import query_tree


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


def average_unoriented(normals: list[np.ndarray]) -> np.ndarray:
    """The normalised mean of several (m, 3) unit normal sets, each flipped to the first set's side first
    (:func:`orient_to_reference`). Raises a ValueError where the aligned sets cancel."""
    if not len(normals):
        raise ValueError("average_unoriented: expected at least one normal set, got none")
    ref = np.asarray(normals[0], dtype=np.float64)
    acc = sum(orient_to_reference(np.asarray(n, dtype=np.float64), ref) for n in normals)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    if (norm == 0).any():
        raise ValueError("average_unoriented: the normal sets cancel at some point (opposite normals?)")
    return acc / norm


#: Neighbours of the propagation graph (viewpoint, exterior and MST orientation).
ORIENT_K = 10


def knn_graph(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric kNN edges (i, j), i < j, of an (n, 3) cloud: two (e,) int arrays."""
    _, idx = query_tree(cKDTree(points), points, k=k + 1)
    i = np.repeat(np.arange(len(points)), k)
    j = idx[:, 1:].ravel()
    a, b = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(a.astype(np.int64) * len(points) + b)
    return key // len(points), key % len(points)


#: Distances, in voxels, of the exterior test's probe pairs, nearest first. A third pair at 4 voxels
#: decided 49-64% of its points rightly on the clean closed train meshes (GT normals; that far out
#: the probes cross narrow gaps into other parts of the solid, ``research/reports/probe_reliability.md``) and
#: turned concave strips of thin CAD parts inward; without it clean train orientation is the same or
#: better on 12 of 14 meshes (``results/orientation.md``). On raw noisy clouds it is more reliable
#: (``research/reports/probe_reliability_med.md``); the pipelines orient those after denoising.
EXTERIOR_PROBE_STEPS = (1.5, 2.5)


def exterior_votes(points: np.ndarray, normals: np.ndarray, *, voxel: float | None = None, max_grid: int = 192,
                   probe_steps: tuple = EXTERIOR_PROBE_STEPS) -> np.ndarray:
    """Per point, in [-1, 1]: +1 if probes along +n land outside and along -n inside, -1 the reverse.

    points, normals : (n, 3). The outside is the empty space connected to the bounding box's border
    on a voxel grid of size ``voxel`` (default: 2.5 times the mean 8-NN spacing).
    probe_steps : increasing probe distances in voxels; the nearest pair of probes that tells the
        two sides apart decides.
    """
    steps = _check_steps(probe_steps)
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
    for t in steps:
        v = (look(points + t * voxel * normals) - look(points - t * voxel * normals)) / 2
        votes = np.where(votes == 0, v, votes)
    return votes


def _propagate(n_points, normals, i, j, signs, votes, k, iterations, vote_weight):
    dots = (normals[i] * normals[j]).sum(1)
    a = sparse.coo_matrix((np.concatenate([dots, dots]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                          shape=(n_points, n_points)).tocsr()
    s = signs.astype(np.float64).copy()
    for _ in range(iterations):
        field = a @ s + vote_weight * votes * k
        new = np.where(field > 1e-9, 1.0, np.where(field < -1e-9, -1.0, s))
        if np.array_equal(new, s):
            break
        s = new
    return s


def vote_consistency(normals: np.ndarray, votes: np.ndarray, i: np.ndarray, j: np.ndarray, comp: np.ndarray,
                     n_comp: int, *, min_dot: float = 0.7) -> np.ndarray:
    """Per connected component, the share of graph edges whose exterior votes agree.

    normals : (n, 3) unoriented; votes : (n,); i, j : (e,) edges; comp : (n,) component labels.
    An edge between two decided points with near-parallel normals (``|n_i . n_j| > min_dot``) agrees
    when the votes imply the same orientation. Returns (n_comp,) in [0, 1]; 1 where no edge counts.
    On a closed surface the votes agree almost everywhere; where the flood fill leaks inside an open
    surface they are close to random.
    """
    d = (normals[i] * normals[j]).sum(1)
    use = (votes[i] != 0) & (votes[j] != 0) & (np.abs(d) > min_dot)
    agree = (np.sign(votes[i]) * np.sign(votes[j]) * np.sign(d) > 0) & use
    total = np.bincount(comp[i[use]], minlength=n_comp)
    good = np.bincount(comp[i[agree]], minlength=n_comp)
    return np.where(total > 0, good / np.maximum(total, 1), 1.0)


def orient_mst(points: np.ndarray, normals: np.ndarray, *, k: int = ORIENT_K) -> np.ndarray:
    """Hoppe's MST propagation over the kNN graph with weights 1 - |n_i . n_j|, then one sign per
    connected component (:func:`outward_flux_signs`).

    points, normals : (n, 3). Returns (n, 3) normals, consistent within each component.
    """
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
        order, pred = breadth_first_order(tree, root, directed=False)
        for v in order[1:]:
            if out[v] @ out[pred[v]] < 0:
                out[v] *= -1
    return out * outward_flux_signs(points, out, comp, ncomp)[comp][:, None]


#: :func:`outward_flux_signs` flips a component only when its flux is below minus this share of the
#: sum of its absolute terms (on flat, open patches the flux is near zero and says nothing).
MIN_FLUX_SHARE = 0.01


def outward_flux_signs(points: np.ndarray, normals: np.ndarray, comp: np.ndarray, n_comp: int) -> np.ndarray:
    """Per component, +1 or -1: the sign that makes its consistently oriented normals point outward.

    points, normals : (n, 3); comp : (n,) component labels. Returns (n_comp,).
    By the divergence theorem a closed surface with outward normals has flux
    sum (p - c) . n dA = 3 x volume > 0 about any centre c; on a uniformly sampled component the sum
    over its points has the same sign, whatever the shape, and stays positive on surfaces with holes
    and where noise or propagation errors flip some normals. Where the flux is near zero (a flat,
    open patch, :data:`MIN_FLUX_SHARE`) the normal at the component's largest-x point is made to
    point to +x instead.
    """
    counts = np.maximum(np.bincount(comp, minlength=n_comp), 1)[:, None]
    centre = np.stack([np.bincount(comp, weights=points[:, d], minlength=n_comp) for d in range(3)], 1) / counts
    terms = ((points - centre[comp]) * normals).sum(1)
    flux = np.bincount(comp, weights=terms, minlength=n_comp)
    scale = np.bincount(comp, weights=np.abs(terms), minlength=n_comp)
    signs = np.where(flux < 0, -1.0, 1.0)
    flat = np.abs(flux) <= MIN_FLUX_SHARE * scale
    if flat.any():
        order = np.lexsort((points[:, 0], comp))  # by component, then x: the last of each run is its largest-x point
        last = order[np.r_[np.flatnonzero(np.diff(comp[order])), len(order) - 1]]
        extreme = np.ones(n_comp)
        extreme[comp[last]] = np.where(normals[last, 0] < 0, -1.0, 1.0)
        signs = np.where(flat, extreme, signs)
    return signs


#: Bumped whenever :func:`orient_normals` gives different results for the same inputs (cached
#: orientations carry it in their key).
ORIENTATION_VERSION = 4
#: Voxel sizes of the exterior test, in mean 8-NN spacings, finest first, and the weight of each
#: scale's vote (chosen on the train split: ``results/orientation.md``).
EXTERIOR_VOXEL_FACTORS = (1.2, 1.5, 3.0)
EXTERIOR_VOXEL_WEIGHTS = (1.0, 1.0, 0.5)
#: A component whose exterior votes agree on fewer of its edges than this is taken for an open
#: surface and oriented by MST instead (``results/orientation.md``).
MIN_VOTE_CONSISTENCY = 0.85
#: A finer grid whose votes agree with the coarsest grid's on fewer of the points both decide is
#: not used on that component. Measured with PCA normals: leaked fine grids on a denoised noisy
#: CAD part (adis16480) agreed on 0.49-0.50; sound ones on closed train meshes on 0.96-1.0,
#: except tray_bottom's thin walls (0.74, where the fine grid is the right one); research/reports/grid_leaks.md.
MIN_GRID_AGREEMENT = 0.65


def orient_to_viewpoint(points: np.ndarray, normals: np.ndarray, viewpoint, *, k: int = ORIENT_K, iterations: int = 50,
                        vote_weight: float = 1.0) -> Orientation:
    """Normals (n, 3) of points (n, 3) turned toward the sensor at ``viewpoint`` (3,) or (n, 3) (one per point): the
    sensor that recorded each point.

    Each point votes with the cosine between its normal and its line of sight; the votes and the
    kNN graph's agreement are combined as in the exterior method (iterated conditional modes), so a
    point seen edge-on, whose cosine is near zero, takes the sign of its neighbours. A normal that then still
    faces away from its sensor (seen nearly edge-on, its estimate tipped past the line of sight) is turned onto
    the horizon (:func:`clamp_to_visible`): a sensor records only the front of a surface, and the turn never
    takes an estimate with the right sign farther from the truth (``research/reports/visibility_clamp_*.md``).
    confidence : |cosine| of each point (before the turn).
    """
    vp = np.asarray(viewpoint, dtype=np.float64)
    if vp.shape not in ((3,), points.shape) or not np.isfinite(vp).all():
        raise ValueError(f"orient_normals: expected a finite viewpoint of shape (3,) or {points.shape}, got shape {vp.shape}")
    sight = vp - points
    dist = np.linalg.norm(sight, axis=1)
    if (dist == 0).any():
        raise ValueError(f"orient_normals: expected a viewpoint off the cloud, got one on {int((dist == 0).sum())} point(s)")
    cos = (normals * sight).sum(1) / dist
    n = len(points)
    if n < 2:
        return Orientation(normals * np.where(cos < 0, -1.0, 1.0)[:, None], np.abs(cos))
    i, j = knn_graph(points, min(k, n - 1))
    s = _propagate(n, normals, i, j, np.where(cos < 0, -1.0, 1.0), cos, k, iterations, vote_weight)
    return Orientation(clamp_to_visible(points, normals * s[:, None], vp), np.abs(cos))


#: What :func:`clamp_to_visible` leaves of the cosine of a normal it turns: just above 0, so that rounding never
#: leaves it facing away.
HORIZON_COS = 1e-9


def clamp_to_visible(points: np.ndarray, normals: np.ndarray, viewpoint) -> np.ndarray:
    """Oriented unit normals (n, 3) of points (n, 3) seen from ``viewpoint`` (3,) or (n, 3), each turned, where it
    faces away from its sensor, the least angle that makes it face it: ``n - c s`` renormalised, ``s`` the unit line
    of sight and ``c = n . s < 0`` (then ``n . s`` is :data:`HORIZON_COS`, a rounding guard; a normal that faces its
    sensor is kept).

    A scanner only records the front of a surface, so a seen point's true normal makes at most 90 degrees with its
    line of sight; this is the projection onto that set. Whenever the estimate is within 90 degrees of the truth,
    it never increases the angle to it (for the truth t and the projection p of n: n . t <= p . t).
    """
    vp = np.asarray(viewpoint, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    sight = vp - np.asarray(points, dtype=np.float64)
    sight = sight / np.maximum(np.linalg.norm(sight, axis=1, keepdims=True), 1e-300)
    c = (n * sight).sum(1)
    away = c < 0
    out = n.copy()
    if away.any():
        m = n[away] - (c[away, None] - HORIZON_COS) * sight[away]
        norm = np.linalg.norm(m, axis=1, keepdims=True)
        # a normal pointing straight away (m = 0): the sign is the only thing wrong with it
        out[away] = np.where(norm > 1e-12, m / np.maximum(norm, 1e-300), -n[away])
    return out


#: ``up`` orientation: a normal with ``|n_z|`` at least this is turned to ``n_z > 0`` outright (slopes up to
#: 72.5 degrees); flatter-than-vertical ones are left to the propagation from their neighbours.
UP_MIN_Z = 0.3
#: ``orient.method: auto`` picks ``up`` for a LAS/LAZ cloud whose longer horizontal side is more than this many
#: times its vertical extent (airborne tiles; ``results/lidar.md``).
UP_EXTENT_RATIO = 2.5


def orient_up(points: np.ndarray, normals: np.ndarray, *, k: int = ORIENT_K, min_z: float = UP_MIN_Z) -> np.ndarray:
    """Normals of an airborne cloud turned up: (n, 3) ``points``, (n, 3) unoriented unit ``normals``.

    Normals with ``|n_z| >= min_z`` get ``n_z > 0``. The others (walls, steep edges) take the sign that agrees
    with the neighbour they are reached from on the minimum spanning tree of the kNN graph (weights
    1 - |n_i . n_j|, as :func:`orient_mst`) rooted at every up-oriented point at once (a virtual root joined to
    each of them), so a wall is oriented from the roof edge or the ground it meets, through the smallest
    turns of the normal. A component with no normal steep enough to decide is oriented by :func:`orient_mst`.
    Returns (n, 3).
    """
    if not 0.0 < min_z <= 1.0:
        raise ValueError(f"orient_up: expected min_z in (0, 1], got {min_z}")
    n = len(points)
    out = np.asarray(normals, dtype=np.float64).copy()
    seed = np.abs(out[:, 2]) >= min_z
    out[seed] *= np.where(out[seed, 2] < 0, -1.0, 1.0)[:, None]
    if n < 2 or seed.all():
        return out
    i, j = knn_graph(points, min(k, n - 1))
    w = 1.0 - np.abs((out[i] * out[j]).sum(1)) + 1e-6
    root = np.flatnonzero(seed)
    # the virtual root n: edges lighter than any kNN edge, so the tree joins every seed to it directly
    rows = np.concatenate([i, np.full(len(root), n)])
    cols = np.concatenate([j, root])
    g = sparse.coo_matrix((np.concatenate([w, np.full(len(root), 1e-9)]), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    tree = minimum_spanning_tree(g)
    tree = tree + tree.T
    reached = np.zeros(n + 1, dtype=bool)
    if len(root):
        order, pred = breadth_first_order(tree, n, directed=False)
        reached[order] = True
        child = order[1:]
        parent = pred[child]
        inner = parent != n
        agree = np.ones(len(child))
        agree[inner] = np.where((out[child[inner]] * out[parent[inner]]).sum(1) < 0, -1.0, 1.0)
        flip = [1.0] * (n + 1)  # parents come before their children in breadth-first order
        for v, p, a in zip(child.tolist(), parent.tolist(), agree.tolist()):
            flip[v] = a * flip[p]
        out *= np.asarray(flip[:n])[:, None]
    rest = ~reached[:n]
    if rest.any():  # components without a decided normal
        out[rest] = orient_mst(points[rest], out[rest], k=min(k, max(1, int(rest.sum()) - 1)))
    return out


def orient_normals(points: np.ndarray, normals: np.ndarray, *, method: str = "exterior", reference: np.ndarray | None = None,
                   viewpoint=None, k: int = ORIENT_K, iterations: int = 50, vote_weight: float = 1.0,
                   voxel_factors: tuple = EXTERIOR_VOXEL_FACTORS, voxel_weights: tuple = EXTERIOR_VOXEL_WEIGHTS,
                   min_vote_consistency: float = MIN_VOTE_CONSISTENCY,
                   min_grid_agreement: float = MIN_GRID_AGREEMENT,
                   probe_steps: tuple = EXTERIOR_PROBE_STEPS, up_min_z: float = UP_MIN_Z) -> Orientation:
    """Outward-consistent normals for an (n, 3) cloud with (n, 3) unoriented unit normals.

    method : ``exterior`` (default), ``mst``, ``up`` (airborne data, :func:`orient_up` with ``up_min_z``),
        ``viewpoint`` (needs ``viewpoint``, (3,) or (n, 3); :func:`orient_to_viewpoint`) or ``reference``
        (needs ``reference`` (n, 3)).
    voxel_factors, voxel_weights : voxel sizes of the exterior test in mean 8-NN spacings, finest
        first, and the weight of each one's vote; a finer grid sees thinner walls, a coarser one
        closes gaps of sparse or noisy sampling.
    probe_steps : distances of the exterior test's probe pairs in voxels (:func:`exterior_votes`).
    min_grid_agreement : a finer grid's votes count on a component only where they agree with the
        coarsest grid's on at least this share of the points both decide (:func:`grid_agreement`):
        on a noisy cloud a fine grid's flood fill can leak through the gaps and vote at chance level,
        while on a clean cloud it disagrees only where it sees walls too thin for the coarse grid.
        0 trusts every grid.
    min_vote_consistency : components whose votes, summed over every grid, agree on fewer edges
        (:func:`vote_consistency`) are oriented by MST (open surfaces, where the flood fill leaks
        inside); 0 disables the check.
    """
    if method == "reference":
        if reference is None:
            raise ValueError("orient_normals: method 'reference' needs reference normals, got none")
        return Orientation(orient_to_reference(normals, reference), np.ones(len(points)))
    if method == "mst":
        return Orientation(orient_mst(points, normals, k=k), np.zeros(len(points)))
    if method == "up":
        return Orientation(orient_up(points, normals, k=k, min_z=up_min_z), np.minimum(np.abs(normals[:, 2]) / up_min_z, 1.0))
    if method == "viewpoint":
        if viewpoint is None:
            raise ValueError("orient_normals: method 'viewpoint' needs a viewpoint, got none")
        return orient_to_viewpoint(points, normals, viewpoint, k=k, iterations=iterations, vote_weight=vote_weight)
    if method != "exterior":
        raise ValueError(f"orient_normals: expected method 'exterior', 'mst', 'up', 'viewpoint' or 'reference', got {method!r}")
    if not 0.0 <= min_vote_consistency <= 1.0:
        raise ValueError(f"orient_normals: expected min_vote_consistency in [0, 1], got {min_vote_consistency}")
    if not 0.0 <= min_grid_agreement <= 1.0:
        raise ValueError(f"orient_normals: expected min_grid_agreement in [0, 1], got {min_grid_agreement}")
    n = len(points)
    if n < 2:
        votes = multiscale_exterior_votes(points, normals, factors=voxel_factors, weights=voxel_weights,
                                          probe_steps=probe_steps)
        return Orientation(normals * np.where(votes < 0, -1.0, 1.0)[:, None], np.minimum(np.abs(votes), 1.0))
    i, j = knn_graph(points, min(k, n - 1))
    n_comp, comp = connected_components(sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)), directed=False)
    ev = trusted_exterior_votes(points, normals, comp, n_comp, factors=voxel_factors, weights=voxel_weights,
                                min_grid_agreement=min_grid_agreement, probe_steps=probe_steps)
    # the open-surface test reads every grid: where all flood fills leak inside, the fine ones vote at random
    open_comp = vote_consistency(normals, ev.every, i, j, comp, n_comp) < min_vote_consistency
    votes = np.where(open_comp[comp], 0.0, ev.trusted)
    s = _propagate(n, normals, i, j, np.sign(votes), votes, k, iterations, vote_weight)
    out = normals * s[:, None]
    undecided = s == 0
    if undecided.any():  # open surfaces and components no exterior test reached: MST within them
        out[undecided] = orient_mst(points[undecided], normals[undecided], k=min(k, max(1, int(undecided.sum()) - 1)))
    return Orientation(out, np.minimum(np.abs(votes), 1.0))


def grid_agreement(votes: np.ndarray, reference: np.ndarray, comp: np.ndarray, n_comp: int) -> np.ndarray:
    """Per component, the share of points decided by both (n,) vote arrays on which their signs agree.

    comp : (n,) component labels. Returns (n_comp,) in [0, 1]; 1 where no point is decided by both.
    """
    both = (votes != 0) & (reference != 0)
    same = both & (np.sign(votes) == np.sign(reference))
    total = np.bincount(comp[both], minlength=n_comp)
    return np.where(total > 0, np.bincount(comp[same], minlength=n_comp) / np.maximum(total, 1), 1.0)


def _check_steps(steps) -> tuple:
    steps = tuple(float(t) for t in steps)
    if not steps or list(steps) != sorted(set(steps)) or steps[0] <= 0:
        raise ValueError(f"exterior probe steps: expected increasing positive distances in voxels, got {steps}")
    return steps


def _check_weights(factors, weights) -> None:
    if len(weights) != len(factors) or min(weights) < 0 or max(weights) <= 0:
        raise ValueError(f"exterior voxel weights: expected {len(factors)} non-negative numbers, not all zero, got {weights}")


def grid_exterior_votes(points: np.ndarray, normals: np.ndarray, factors=EXTERIOR_VOXEL_FACTORS, *,
                        probe_steps: tuple = EXTERIOR_PROBE_STEPS) -> np.ndarray:
    """The exterior votes (:func:`exterior_votes`) on each of several grids, voxel = factor x mean 8-NN spacing.

    points, normals : (n, 3); factors : increasing positive voxel factors. Returns (len(factors), n)
    votes in {-1, -0.5, 0, 0.5, 1}.
    """
    if not factors or list(factors) != sorted(factors) or min(factors) <= 0:
        raise ValueError(f"exterior voxel factors: expected increasing positive numbers, got {factors}")
    d, _ = cKDTree(points).query(points[:: max(1, len(points) // 5000)], k=min(9, len(points)))
    spacing = float(np.atleast_2d(d)[:, -1].mean())
    return np.stack([exterior_votes(points, normals, voxel=f * spacing, probe_steps=probe_steps) for f in factors])


def multiscale_exterior_votes(points: np.ndarray, normals: np.ndarray, factors=EXTERIOR_VOXEL_FACTORS,
                              weights=EXTERIOR_VOXEL_WEIGHTS, *, probe_steps: tuple = EXTERIOR_PROBE_STEPS) -> np.ndarray:
    """Weighted sum of :func:`grid_exterior_votes`, every grid trusted: (n,) in [-sum(weights), sum(weights)]."""
    _check_weights(factors, weights)
    return np.asarray(weights, dtype=np.float64) @ grid_exterior_votes(points, normals, factors, probe_steps=probe_steps)


class ExteriorVotes(NamedTuple):
    """trusted : (n,) weighted votes of the grids used on each component; every : (n,) of all grids."""

    trusted: np.ndarray
    every: np.ndarray


def trusted_exterior_votes(points: np.ndarray, normals: np.ndarray, comp: np.ndarray, n_comp: int, *,
                           factors=EXTERIOR_VOXEL_FACTORS, weights=EXTERIOR_VOXEL_WEIGHTS,
                           min_grid_agreement: float = MIN_GRID_AGREEMENT,
                           probe_steps: tuple = EXTERIOR_PROBE_STEPS) -> ExteriorVotes:
    """Weighted sums of the grids' exterior votes: over the grids used on each component (comp : (n,)
    labels), those that agree with the coarsest grid on ``min_grid_agreement`` of the points both
    decide, and over every grid."""
    _check_weights(factors, weights)
    grids = grid_exterior_votes(points, normals, factors, probe_steps=probe_steps)
    trusted = np.zeros(len(points))
    for w, v in zip(weights, grids):
        used = grid_agreement(v, grids[-1], comp, n_comp) >= min_grid_agreement
        trusted += w * np.where(used[comp], v, 0.0)
    return ExteriorVotes(trusted, np.asarray(weights, dtype=np.float64) @ grids)

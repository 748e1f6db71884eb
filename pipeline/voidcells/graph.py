"""Particle graph of a periodic disc packing: canonical contacts, crossings, pruning.

Arrays in, arrays out.  A contact ``p-q`` carries an integer image shift ``S`` so the
branch vector is ``b_pq = x_q + H S - x_p`` (``H`` has the cell vectors as columns).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = [
    "canonical_contacts",
    "branch_vectors",
    "find_crossings",
    "resolve_crossings",
    "prune_graph",
]


def canonical_contacts(contact_i, contact_j, contact_shift):
    """Deduplicate a contact list given in either orientation.

    Each contact is stored once as ``(p, q, S)`` with ``p < q`` (a particle touching its
    own image, ``p == q``, keeps the lexicographically positive shift; a zero-shift
    self contact is dropped).  Rows are returned sorted (by p, q, S), which makes every
    later step independent of the input order and orientation.
    """
    i = np.asarray(contact_i, dtype=np.int64).ravel()
    j = np.asarray(contact_j, dtype=np.int64).ravel()
    s = np.asarray(contact_shift, dtype=np.int64).reshape(-1, 2)
    if not (i.shape == j.shape and i.shape[0] == s.shape[0]):
        raise ValueError("contact_i, contact_j and contact_shift must have matching lengths")
    flip = (i > j) | ((i == j) & ((s[:, 0] < 0) | ((s[:, 0] == 0) & (s[:, 1] < 0))))
    p = np.where(flip, j, i)
    q = np.where(flip, i, j)
    S = np.where(flip[:, None], -s, s)
    ok = ~((p == q) & (S[:, 0] == 0) & (S[:, 1] == 0))
    rows = np.column_stack([p[ok], q[ok], S[ok]])
    if rows.shape[0] == 0:
        return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.int64))
    rows = np.unique(rows, axis=0)
    return rows[:, 0].copy(), rows[:, 1].copy(), rows[:, 2:4].copy()


def branch_vectors(positions, cell, ei, ej, es):
    """``b = x_j + H S - x_i`` for every edge."""
    x = np.asarray(positions, dtype=float)
    H = np.asarray(cell, dtype=float)
    return x[ej] + es @ H.T - x[ei]


def _cell_widths(H):
    """Distances between opposite faces of the periodic cell."""
    det = abs(np.linalg.det(H))
    return det / np.linalg.norm(H[:, 1]), det / np.linalg.norm(H[:, 0])


def find_crossings(positions, cell, ei, ej, es):
    """Pairs ``(e1, e2)``, ``e1 < e2``, of edges whose branch segments cross properly.

    Edges that share a particle are never reported (they meet at the shared centre).
    Periodic images are handled by replicating segment midpoints over enough image
    layers; candidate pairs come from a k-d tree on the midpoints.
    """
    E = len(ei)
    if E < 2:
        return np.zeros((0, 2), np.int64)
    x = np.asarray(positions, dtype=float)
    H = np.asarray(cell, dtype=float)
    Hinv = np.linalg.inv(H)
    b = branch_vectors(x, H, ei, ej, es)
    mid = x[ei] + 0.5 * b
    frac = mid @ Hinv.T
    shift0 = np.floor(frac)
    mid = mid - shift0 @ H.T  # wrapped midpoints
    start = mid - 0.5 * b
    r = float(np.sqrt((b * b).sum(1)).max())
    w = min(_cell_widths(H))
    layers = int(np.ceil(r / w)) if r > 0 else 0
    rng = np.arange(-layers, layers + 1)
    imgs = np.array([(a, c) for a in rng for c in rng], dtype=float)  # (T,2)
    T = len(imgs)
    img_pts = (mid[None, :, :] + (imgs @ H.T)[:, None, :]).reshape(-1, 2)
    tree_img = cKDTree(img_pts)
    tree = cKDTree(mid)
    pairs = tree.sparse_distance_matrix(tree_img, r * (1 + 1e-12), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64)
    e1 = pairs["i"].astype(np.int64)
    k = pairs["j"].astype(np.int64)
    e2 = k % E
    t = k // E
    sel = (e1 < e2)
    sel &= (ei[e1] != ei[e2]) & (ei[e1] != ej[e2]) & (ej[e1] != ei[e2]) & (ej[e1] != ej[e2])
    e1, e2, t = e1[sel], e2[sel], t[sel]
    a1 = start[e1]
    d1 = b[e1]
    a2 = start[e2] + imgs[t] @ H.T
    d2 = b[e2]

    def cross(u, v):
        return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]

    o1 = cross(d1, a2 - a1)
    o2 = cross(d1, a2 + d2 - a1)
    o3 = cross(d2, a1 - a2)
    o4 = cross(d2, a1 + d1 - a2)
    scale = (np.sqrt((d1 * d1).sum(1)) * np.sqrt((d2 * d2).sum(1))) * 1e-12
    hit = (o1 * o2 < 0) & (o3 * o4 < 0)
    hit &= (np.abs(o1) > scale) & (np.abs(o2) > scale) & (np.abs(o3) > scale) & (np.abs(o4) > scale)
    out = np.column_stack([e1[hit], e2[hit]])
    if len(out):
        out = np.unique(out, axis=0)
    return out.astype(np.int64).reshape(-1, 2)


def resolve_crossings(positions, radii, cell, ei, ej, es, alive=None):
    """Drop one contact of every crossing pair; returns ``(alive_mask, n_dropped)``.

    Rule (deterministic): pairs are visited in lexicographic order of their canonical
    edge indices; if both contacts are still present, the one with the smaller overlap
    ``r_p + r_q - |b_pq|`` is dropped (ties: the one with the larger canonical index).
    """
    E = len(ei)
    alive = np.ones(E, bool) if alive is None else alive.copy()
    idx = np.flatnonzero(alive)
    pairs = find_crossings(positions, cell, ei[idx], ej[idx], es[idx])
    if len(pairs) == 0:
        return alive, 0
    pairs = idx[pairs]
    b = branch_vectors(positions, cell, ei, ej, es)
    rad = np.asarray(radii, dtype=float)
    overlap = rad[ei] + rad[ej] - np.sqrt((b * b).sum(1))
    dropped = 0
    for e1, e2 in pairs.tolist():
        if alive[e1] and alive[e2]:
            victim = e1 if overlap[e1] < overlap[e2] else e2
            alive[victim] = False
            dropped += 1
    return alive, dropped


def prune_graph(n_particles, ei, ej, alive=None):
    """Prune rattlers, then pendants to a fixed point, then keep the largest component.

    Returns ``(node_alive, edge_alive, counts)`` with counts ``n_rattlers`` (no contact
    at all), ``n_pendants`` (removed by the repeated degree <= 1 pruning) and
    ``n_outside_largest_component``.
    """
    N = int(n_particles)
    E = len(ei)
    edge = np.ones(E, bool) if alive is None else alive.copy()
    deg = np.bincount(ei[edge], minlength=N) + np.bincount(ej[edge], minlength=N)
    node = deg > 0
    n_rattlers = int(N - node.sum())
    n_pendants = 0
    while True:
        weak = node & (deg <= 1)
        if not weak.any():
            break
        n_pendants += int(weak.sum())
        node &= ~weak
        kill = edge & (weak[ei] | weak[ej])
        edge &= ~kill
        deg = np.bincount(ei[edge], minlength=N) + np.bincount(ej[edge], minlength=N)
    n_out = 0
    if node.any():
        g = coo_matrix((np.ones(int(edge.sum())), (ei[edge], ej[edge])), shape=(N, N))
        _, labels = connected_components(g, directed=False)
        counts = np.bincount(labels[node], minlength=labels.max() + 1)
        big = int(np.argmax(counts))
        keep = node & (labels == big)
        n_out = int(node.sum() - keep.sum())
        node = keep
        edge &= node[ei] & node[ej]
    return node, edge, {
        "n_rattlers": n_rattlers,
        "n_pendants": n_pendants,
        "n_outside_largest_component": n_out,
    }

"""Void cells: the faces of the particle graph embedded on the torus.

At every particle the half-edges are sorted counter-clockwise by the angle of their
branch vector.  The successor of half-edge ``p->q`` is ``q->r`` with ``r`` the neighbour
just before ``p`` in the counter-clockwise order at ``q``; the orbits of this
permutation are the faces, each traversed counter-clockwise (interior on the left,
positive area).  Faces are unwrapped by accumulating the integer image shifts of their
half-edges from the face's first vertex.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .graph import canonical_contacts, prune_graph, resolve_crossings

__all__ = ["VoidCells", "VoidCellError", "extract_void_cells", "walk_faces"]

#: relative tolerance on |sum A_f - det H| / det H used by ``strict`` extraction
AREA_SUM_RTOL = 1e-9


class VoidCellError(ValueError):
    """An extracted snapshot violates one of the topological/geometric invariants."""


def _readonly(a):
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class VoidCells:
    """Void cells of one snapshot (CSR layout over faces).

    Face ``f`` has vertices ``vertices[offsets[f]:offsets[f+1]]`` (particle indices, in
    counter-clockwise order) with ``vertex_shifts`` the integer image shift of each vertex
    accumulated from the face's first vertex, so the unwrapped vertex position is
    ``positions[v] + cell @ S``.  A particle may appear more than once around a face
    (cut vertex); ``valence`` counts distinct particles.
    """

    offsets: np.ndarray  # (F+1,) int64
    vertices: np.ndarray  # (M,) int64
    vertex_shifts: np.ndarray  # (M,2) int64
    area: np.ndarray  # (F,) m^2
    centroid: np.ndarray  # (F,2) m, wrapped into the cell
    valence: np.ndarray  # (F,) int64
    invariants: dict = field(default_factory=dict)
    positions: np.ndarray = None  # (N,2) snapshot positions used for the geometry
    cell: np.ndarray = None  # (2,2) H of the snapshot
    edge_i: np.ndarray = None  # (E,) the pruned particle graph, canonical p < q
    edge_j: np.ndarray = None
    edge_shift: np.ndarray = None  # (E,2)

    @property
    def n_faces(self) -> int:
        return int(len(self.offsets) - 1)

    @property
    def face_sizes(self) -> np.ndarray:
        """Number of vertices (= edges) around each face, with repetitions."""
        return np.diff(self.offsets)

    def face_index(self) -> np.ndarray:
        """Face id of every entry of ``vertices``."""
        return np.repeat(np.arange(self.n_faces), self.face_sizes)

    def unwrapped_vertices(self, positions=None, cell=None) -> np.ndarray:
        """(M,2) unwrapped Cartesian vertex coordinates ``x_v + H S``."""
        x = self.positions if positions is None else np.asarray(positions, float)
        H = self.cell if cell is None else np.asarray(cell, float)
        return x[self.vertices] + self.vertex_shifts @ H.T

    def polygons(self, cell=None, positions=None, wrap: str = "centroid"):
        """List of (m_f, 2) arrays of unwrapped vertex coordinates, one per face.

        ``wrap="centroid"`` translates each polygon by a lattice vector so that its
        centroid lies inside the cell (the polygon itself may stick out; draw it again
        shifted by the cell vectors to tile the periodic picture); ``wrap="first"`` keeps
        the first vertex inside the cell.
        """
        H = self.cell if cell is None else np.asarray(cell, float)
        X = self.unwrapped_vertices(positions, H)
        if wrap == "centroid":
            fid = self.face_index()
            sizes = self.face_sizes
            c = np.add.reduceat(X, self.offsets[:-1], axis=0) / sizes[:, None]
            t = np.floor(c @ np.linalg.inv(H).T)
            X = X - (t @ H.T)[fid]
        elif wrap != "first":
            raise ValueError("wrap must be 'centroid' or 'first'")
        return np.split(X, self.offsets[1:-1])


def walk_faces(positions, cell, ei, ej, es):
    """Faces of the graph with edges ``(ei, ej, es)`` on the torus.

    Returns ``(offsets, half_edges, org, shift)`` where ``half_edges`` lists the half-edge
    ids of every face in walk order (CSR over ``offsets``); half-edge ``h < E`` is
    ``ei[h] -> ej[h]`` with shift ``es[h]`` and ``h + E`` its twin.
    """
    x = np.asarray(positions, float)
    H = np.asarray(cell, float)
    E = len(ei)
    org = np.concatenate([ei, ej])
    dst = np.concatenate([ej, ei])
    sh = np.concatenate([es, -es])
    b = x[dst] + sh @ H.T - x[org]
    ang = np.arctan2(b[:, 1], b[:, 0])
    order = np.lexsort((ang, org))
    rank = np.empty_like(order)
    rank[order] = np.arange(2 * E)
    deg = np.bincount(org, minlength=len(x))
    start = np.cumsum(deg) - deg
    twin = (np.arange(2 * E) + E) % (2 * E)
    q = org[twin]
    prevpos = start[q] + (rank[twin] - start[q] - 1) % np.maximum(deg[q], 1)
    nxt = order[prevpos]
    # orbits of the successor permutation (deterministic: from the lowest half-edge)
    nxt_l = nxt.tolist()
    seen = bytearray(2 * E)
    walk = []
    offs = [0]
    for h0 in range(2 * E):
        if seen[h0]:
            continue
        h = h0
        while not seen[h]:
            seen[h] = 1
            walk.append(h)
            h = nxt_l[h]
        offs.append(len(walk))
    return np.asarray(offs, np.int64), np.asarray(walk, np.int64), org, sh


def extract_void_cells(positions, radii, cell, contact_i, contact_j, contact_shift,
                       *, strict: bool = True) -> VoidCells:
    """Void cells of a periodic disc packing.

    Parameters
    ----------
    positions : (N,2) Cartesian centres (m), inside the cell.
    radii : (N,) radii (m); used only to rank contacts when crossings are resolved.
    cell : (2,2) H, columns are the cell vectors.
    contact_i, contact_j, contact_shift : the contacts with overlap > 0, one entry per
        contact in either orientation (duplicates are merged), ``b = x_j + H S - x_i``.
    strict : raise :class:`VoidCellError` if an invariant fails (an open face, i.e. one
        whose shifts do not sum to zero because the network does not span the torus;
        a non-positive area; V - E + F != 0; areas not summing to det H).

    Pipeline: canonical contacts -> drop one contact of each crossing pair -> prune
    rattlers, pendants (to a fixed point), keep the largest component -> face walk.
    """
    x = np.asarray(positions, dtype=float)
    H = np.asarray(cell, dtype=float)
    N = len(x)
    ei, ej, es = canonical_contacts(contact_i, contact_j, contact_shift)
    alive, n_cross = resolve_crossings(x, radii, H, ei, ej, es)
    node, edge, counts = prune_graph(N, ei, ej, alive)
    ei, ej, es = ei[edge], ej[edge], es[edge]
    V = int(node.sum())
    E = len(ei)

    offsets, walk, org, sh = walk_faces(x, H, ei, ej, es)
    F = len(offsets) - 1
    M = len(walk)
    fid = np.repeat(np.arange(F), np.diff(offsets))
    verts = org[walk]
    hs = sh[walk]
    # accumulated shift of vertex k = sum of the shifts of the half-edges before it
    cs = np.cumsum(hs, axis=0)
    face_total = cs[offsets[1:] - 1] - np.concatenate([[[0, 0]], cs[offsets[1:-1] - 1]]) \
        if F else np.zeros((0, 2), np.int64)
    base = np.concatenate([[[0, 0]], cs[:-1]]) if M else np.zeros((0, 2), np.int64)
    first = offsets[:-1]
    vshift = base - base[first][fid] if M else base
    vshift = vshift.astype(np.int64)

    X = x[verts] + vshift @ H.T
    Y = X - X[first][fid]
    nxt = np.arange(M) + 1
    if M:
        nxt[offsets[1:] - 1] = first
    cr = Y[:, 0] * Y[nxt, 1] - Y[:, 1] * Y[nxt, 0]
    if F:
        area = 0.5 * np.add.reduceat(cr, first)
        with np.errstate(divide="ignore", invalid="ignore"):
            cen = np.add.reduceat((Y + Y[nxt]) * cr[:, None], first, axis=0) / (6.0 * area[:, None])
        cen = cen + X[first]
        cen = cen - np.nan_to_num(np.floor(cen @ np.linalg.inv(H).T)) @ H.T
        # closure: |sum of the branch vectors b = x_q + H S - x_p| around each face
        b_h = x[np.concatenate([ej, ei])[walk]] + hs @ H.T - x[verts]
        closure = np.sqrt((np.add.reduceat(b_h, first, axis=0) ** 2).sum(1))
        key = np.unique(fid * np.int64(N) + verts)
        valence = np.bincount(key // N, minlength=F).astype(np.int64)
    else:
        area = np.zeros(0)
        cen = np.zeros((0, 2))
        closure = np.zeros(0)
        valence = np.zeros(0, np.int64)

    detH = float(np.linalg.det(H))
    n_open = int(np.any(face_total != 0, axis=1).sum()) if F else 0
    mean_n = 2.0 * E / V if V else float("nan")
    mean_l = 2.0 * E / F if F else float("nan")
    inv = {
        "n_vertices": V,
        "n_edges": E,
        "n_faces": F,
        "euler": V - E + F,
        "area_sum_rel_error": float(abs(area.sum() - detH) / abs(detH)),
        "crossings_resolved": int(n_cross),
        **counts,
        "mean_coordination": mean_n,
        "mean_valence": float(valence.mean()) if F else float("nan"),
        "mean_face_size": mean_l,
        # 1/<n> + 1/<l> = 1/2 with l the valence: 0 (to round-off) unless a face meets a disc twice (a cut
        # vertex: valence < face size), then > 0. With l = 2E/F it would be V - E + F = 0 restated
        "coordination_valence_residual": (1.0 / mean_n + 1.0 / float(valence.mean()) - 0.5) if (V and F)
        else float("nan"),
        "n_cut_vertex_faces": int(np.count_nonzero(np.diff(offsets) > valence)) if F else 0,
        "closure_max": float(closure.max()) if F else 0.0,
        "n_open_faces": n_open,
        "min_area": float(area.min()) if F else float("nan"),
    }
    if strict:
        bad = []
        if F == 0:
            bad.append("no faces")
        if n_open:
            bad.append(f"{n_open} open face(s) (network does not span the torus)")
        if F and inv["min_area"] <= 0:
            bad.append("non-positive face area")
        if inv["euler"] != 0:
            bad.append(f"V - E + F = {inv['euler']}")
        if F and inv["area_sum_rel_error"] > AREA_SUM_RTOL:
            bad.append(f"area sum relative error {inv['area_sum_rel_error']:.3g}")
        if bad:
            raise VoidCellError("void-cell invariants violated: " + "; ".join(bad)
                                + f" (invariants: {inv})")
    return VoidCells(
        offsets=_readonly(offsets),
        vertices=_readonly(verts.astype(np.int64)),
        vertex_shifts=_readonly(vshift),
        area=_readonly(area),
        centroid=_readonly(cen),
        valence=_readonly(valence),
        invariants=inv,
        positions=_readonly(x.copy()),
        cell=_readonly(H.copy()),
        edge_i=_readonly(ei),
        edge_j=_readonly(ej),
        edge_shift=_readonly(es),
    )

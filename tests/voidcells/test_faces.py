"""Tests of pipeline.voidcells.faces: the face walk on the torus and its invariants."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from pipeline.voidcells import VoidCellError, extract_void_cells

from ._packings import contacts, hex_lattice, random_packing, square_lattice, wrap

SETTINGS = settings(max_examples=15, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def four_disc_cell(a=1.0, b=1.5):
    """Four discs on a 2 x 2 rectangular lattice (spacing a, b) in a periodic cell:
    every pair of neighbours touches twice (directly and through the boundary)."""
    x = np.array([[a / 2, b / 2], [3 * a / 2, b / 2], [3 * a / 2, 3 * b / 2], [a / 2, 3 * b / 2]])
    H = np.diag([2 * a, 2 * b])
    r = np.full(4, 0.51 * max(a, b))  # all four neighbour contacts overlap, no diagonals
    ci = np.array([0, 1, 3, 2, 0, 3, 1, 2])
    cj = np.array([1, 0, 2, 3, 3, 0, 2, 1])
    cs = np.array([[0, 0], [1, 0], [0, 0], [1, 0], [0, 0], [0, 1], [0, 0], [0, 1]])
    return x, r, H, ci, cj, cs


def check_invariants(c, H):
    inv = c.invariants
    assert inv["euler"] == inv["n_vertices"] - inv["n_edges"] + inv["n_faces"] == 0
    assert inv["n_open_faces"] == 0
    assert inv["area_sum_rel_error"] < 1e-12
    assert np.isclose(c.area.sum(), np.linalg.det(H), rtol=1e-12)
    assert np.all(c.area > 0) and inv["min_area"] > 0
    assert inv["closure_max"] < 1e-12 * np.sqrt(abs(np.linalg.det(H)))
    # 1/<n> + 1/<l> = 1/2 with the valence l: exact without cut-vertex faces, else above it
    resid = 1 / inv["mean_coordination"] + 1 / c.valence.mean() - 0.5
    assert inv["coordination_valence_residual"] == resid
    assert inv["n_cut_vertex_faces"] == np.count_nonzero(np.diff(c.offsets) > c.valence)
    assert abs(resid) < 1e-12 if inv["n_cut_vertex_faces"] == 0 else resid > 1e-6
    # integer shifts of every face sum to zero: recompute from the unwrapped polygon
    X = c.unwrapped_vertices()
    for f in range(c.n_faces):
        s = slice(c.offsets[f], c.offsets[f + 1])
        P = X[s]
        A = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - P[:, 1] * np.roll(P[:, 0], -1))
        assert np.isclose(A, c.area[f], rtol=1e-10)
    fr = c.centroid @ np.linalg.inv(H).T
    assert np.all((fr >= 0) & (fr < 1))
    assert np.all(c.valence >= 3)
    assert np.all(c.valence <= np.diff(c.offsets))


def regular_triangulation_faces(c, radii):
    """Independent construction: weighted Delaunay (regular) triangulation of the 3 x 3
    periodic images of the graph's particles (lower hull of (x, |x|^2 - r^2)); keep the
    triangles whose centroid lies in the cell and merge them across non-contact edges.
    Returns a sorted list of (sorted distinct particle tuple, area)."""
    x, H = c.positions, c.cell
    nodes = np.unique(c.vertices)
    offs = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)])
    P = (x[nodes][None] + (offs @ H.T)[:, None]).reshape(-1, 2)
    pid = np.tile(nodes, len(offs))
    img = np.repeat(offs, len(nodes), axis=0)
    z = (P ** 2).sum(1) - radii[pid] ** 2
    hull = ConvexHull(np.column_stack([P, z]))
    lower = hull.equations[:, 2] < 0
    tri = hull.simplices
    Hinv = np.linalg.inv(H)
    cen = P[tri].mean(1)
    T = np.floor(cen @ Hinv.T).astype(int)

    def key(t):
        return tuple(sorted((int(pid[v]), *(img[v] - T[t]).tolist()) for v in tri[t]))

    central = [t for t in np.flatnonzero(lower) if (T[t] == 0).all()]
    index = {key(t): k for k, t in enumerate(central)}
    assert len(index) == len(central)
    contact = set()
    for p, q, s in zip(c.edge_i, c.edge_j, c.edge_shift):
        contact.add((int(p), int(q), int(s[0]), int(s[1])))
        contact.add((int(q), int(p), -int(s[0]), -int(s[1])))
    parent = list(range(len(central)))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    found = set()
    for k, t in enumerate(central):
        for o in range(3):
            u, v = [tri[t][m] for m in range(3) if m != o]
            s = img[v] - img[u]
            e = (int(pid[u]), int(pid[v]), int(s[0]), int(s[1]))
            if e in contact:
                found.add(e)
                found.add((e[1], e[0], -e[2], -e[3]))
                continue
            nb = hull.neighbors[t][o]
            assert lower[nb]
            a, b = find(k), find(index[key(nb)])
            parent[a] = b
    # precondition of the comparison: every contact is an edge of the triangulation
    assert len(found) == len(contact)
    groups = {}
    for k, t in enumerate(central):
        u, v = P[tri[t][1]] - P[tri[t][0]], P[tri[t][2]] - P[tri[t][0]]
        a = abs(u[0] * v[1] - u[1] * v[0]) / 2
        g = groups.setdefault(find(k), [set(), 0.0])
        g[0].update(int(pid[v]) for v in tri[t])
        g[1] += a
    return sorted((tuple(sorted(s)), a) for s, a in groups.values())


class TestExtractVoidCells:
    def test_square_lattice(self):
        x, r, H = square_lattice(5, 4, a=2e-3, b=1.5e-3)
        c = extract_void_cells(x, r, H, *contacts(x, r, H))
        assert c.n_faces == 20
        assert np.all(c.valence == 4) and np.all(np.diff(c.offsets) == 4)
        np.testing.assert_allclose(c.area, 2e-3 * 1.5e-3, rtol=1e-12)
        assert c.invariants["mean_coordination"] == 4
        check_invariants(c, H)
        # every face is an axis-aligned rectangle centred on a lattice void
        fr = c.centroid / [2e-3, 1.5e-3]
        np.testing.assert_allclose(fr - np.round(fr), 0, atol=1e-9)

    def test_hexagonal_lattice(self):
        x, r, H = hex_lattice(6, 4, a=1e-3)
        c = extract_void_cells(x, r, H, *contacts(x, r, H))
        assert c.n_faces == 2 * len(x)
        assert np.all(c.valence == 3)
        np.testing.assert_allclose(c.area, np.sqrt(3) / 4 * 1e-6, rtol=1e-12)
        assert c.invariants["mean_coordination"] == 6
        check_invariants(c, H)

    def test_four_disc_cell(self):
        x, r, H, ci, cj, cs = four_disc_cell()
        c = extract_void_cells(x, r, H, ci, cj, cs)
        assert (c.invariants["n_vertices"], c.invariants["n_edges"], c.n_faces) == (4, 8, 4)
        np.testing.assert_allclose(c.area, 1.5)
        assert np.all(c.valence == 4)
        np.testing.assert_allclose(np.sort(c.centroid[:, 0]), [0, 0, 1, 1], atol=1e-12)
        check_invariants(c, H)
        # three of the four cells cross the boundary: nonzero accumulated shifts
        crossing = [np.any(c.vertex_shifts[c.offsets[f]:c.offsets[f + 1]] != 0)
                    for f in range(4)]
        assert sum(crossing) == 3

    def test_faces_are_counter_clockwise_in_order(self):
        x, r, H = square_lattice(3, 3)
        c = extract_void_cells(x, r, H, *contacts(x, r, H))
        for P in c.polygons():
            d = P - P.mean(0)
            ang = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
            assert np.all(np.diff(ang) > 0)

    def test_crossing_contact_is_resolved_and_counted(self):
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        ci, cj, cs = np.r_[ci, 0, 1], np.r_[cj, 5, 4], np.r_[cs, [[0, 0], [0, 0]]]
        c = extract_void_cells(x, r, H, ci, cj, cs)
        assert c.invariants["crossings_resolved"] == 1
        assert c.n_faces == 17  # one square split into two triangles
        assert sorted(np.bincount(c.valence).tolist()) == [0, 0, 0, 2, 15]
        check_invariants(c, H)

    def test_a_cell_that_meets_a_disc_twice_breaks_the_valence_identity(self):
        # a triangle of two small discs a, b and lattice disc 0 hangs into the void square next to 0: that
        # square's walk meets 0 twice (a cut vertex), its valence is one less than its vertex count
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        x = np.vstack([x, [[0.45, 0.3], [0.3, 0.45]]])
        r = np.r_[r, 0.05, 0.05]
        ci, cj, cs = np.r_[ci, 0, 0, 16], np.r_[cj, 16, 17, 17], np.r_[cs, [[0, 0], [0, 0], [0, 0]]]
        c = extract_void_cells(x, r, H, ci, cj, cs)
        inv = c.invariants
        assert inv["n_cut_vertex_faces"] == 1
        # V = 18, E = 32 + 3, F = 16 + 1 (the triangle): <n> = 70/18; valences 15 x 4, 3, and 6 around the
        # square with the triangle in it (its walk: 4 lattice discs, a, b, and 0 again: 7 vertices)
        assert (inv["n_vertices"], inv["n_edges"], inv["n_faces"]) == (18, 35, 17)
        assert sorted(np.diff(c.offsets).tolist()) == [3] + [4] * 15 + [7]
        assert inv["coordination_valence_residual"] == pytest.approx(18 / 70 + 17 / 69 - 0.5, rel=1e-12)
        check_invariants(c, H)

    def test_pruning_counts_reach_the_invariants(self):
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        # a pendant disc in the void at (1,1) touching particle 0, a rattler in (3,3)
        x = np.vstack([x, [[0.75, 0.75], [3.0, 3.0]]])
        r = np.r_[r, 0.05, 0.05]
        ci, cj, cs = np.r_[ci, 0], np.r_[cj, 16], np.r_[cs, [[0, 0]]]
        c = extract_void_cells(x, r, H, ci, cj, cs)
        inv = c.invariants
        assert (inv["n_rattlers"], inv["n_pendants"], inv["n_outside_largest_component"]) \
            == (1, 1, 0)
        assert c.n_faces == 16 and 16 not in c.vertices and 17 not in c.vertices

    def test_orientation_and_order_of_contacts_do_not_matter(self):
        x, r, H, ci, cj, cs = random_packing(150, 4)
        a = extract_void_cells(x, r, H, ci, cj, cs)
        rng = np.random.default_rng(0)
        perm = rng.permutation(len(ci))
        flip = rng.random(len(ci)) < 0.5
        b = extract_void_cells(x, r, H, np.where(flip, cj, ci)[perm],
                               np.where(flip, ci, cj)[perm],
                               np.where(flip[:, None], -cs, cs)[perm])
        for name in ("offsets", "vertices", "vertex_shifts", "area", "centroid", "valence"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))

    @SETTINGS
    @given(seed=st.integers(0, 10_000), shear=st.sampled_from([0.0, 0.25, -0.4]))
    def test_random_dense_packings_invariants(self, seed, shear):
        x, r, H, ci, cj, cs = random_packing(120, seed, shear=shear, iters=100)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        check_invariants(c, H)
        assert c.invariants["n_vertices"] > 0.8 * len(x)

    @pytest.mark.parametrize("seed,shear", [(0, 0.0), (1, 0.3), (7, -0.2)])
    def test_agrees_with_regular_triangulation(self, seed, shear):
        x, r, H, ci, cj, cs = random_packing(150, seed, shear=shear)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        ref = regular_triangulation_faces(c, r)
        got = sorted((tuple(sorted(set(c.vertices[c.offsets[f]:c.offsets[f + 1]].tolist()))),
                      c.area[f]) for f in range(c.n_faces))
        assert [k for k, _ in got] == [k for k, _ in ref]
        np.testing.assert_allclose([a for _, a in got], [a for _, a in ref], rtol=1e-9)

    def test_same_lattice_in_a_sheared_cell_description(self):
        """The rectangular periodic packing described by the sheared cell
        H' = [[L1, L1], [0, L2]] (same lattice of images) gives the same cells."""
        x, r, H, ci, cj, cs = random_packing(120, 5)
        a = extract_void_cells(x, r, H, ci, cj, cs)
        H2 = np.array([[H[0, 0], H[0, 0]], [0.0, H[1, 1]]])
        x2 = wrap(x, H2)
        b = extract_void_cells(x2, r, H2, *contacts(x2, r, H2))
        check_invariants(b, H2)
        assert a.n_faces == b.n_faces
        np.testing.assert_allclose(np.sort(a.area), np.sort(b.area), rtol=1e-10)

    def test_non_spanning_network_is_rejected(self):
        # a single row of touching discs: a ring around the torus in x only
        x = np.column_stack([np.arange(5) + 0.5, np.full(5, 0.5)])
        H = np.diag([5.0, 5.0])
        r = np.full(5, 0.51)
        ci, cj, cs = contacts(x, r, H)
        with pytest.raises(VoidCellError, match="open face|V - E"):
            extract_void_cells(x, r, H, ci, cj, cs)
        c = extract_void_cells(x, r, H, ci, cj, cs, strict=False)
        assert c.invariants["n_open_faces"] > 0 or c.invariants["euler"] != 0

    def test_result_is_read_only(self):
        x, r, H, ci, cj, cs = four_disc_cell()
        c = extract_void_cells(x, r, H, ci, cj, cs)
        with pytest.raises(ValueError):
            c.area[0] = 1.0


class TestPolygons:
    def test_polygons_match_area_and_centroid(self):
        x, r, H, ci, cj, cs = random_packing(120, 6, shear=0.3)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        polys = c.polygons(H)
        assert len(polys) == c.n_faces
        Hinv = np.linalg.inv(H)
        for f, P in enumerate(polys):
            xs, ys = P[:, 0], P[:, 1]
            xn, yn = np.roll(xs, -1), np.roll(ys, -1)
            cr = xs * yn - xn * ys
            A = cr.sum() / 2
            C = np.array([((xs + xn) * cr).sum(), ((ys + yn) * cr).sum()]) / (6 * A)
            assert np.isclose(A, c.area[f], rtol=1e-10)
            fr = C @ Hinv.T
            # the polygon's own centroid is the stored (wrapped) one up to a lattice vector
            d = fr - c.centroid[f] @ Hinv.T
            np.testing.assert_allclose(d - np.round(d), 0, atol=1e-9)

    def test_first_vertex_wrap(self):
        x, r, H, ci, cj, cs = four_disc_cell()
        c = extract_void_cells(x, r, H, ci, cj, cs)
        for f, P in enumerate(c.polygons(H, wrap="first")):
            np.testing.assert_allclose(P[0], x[c.vertices[c.offsets[f]]])

"""Tests of pipeline.voidcells.graph: canonical contacts, crossings, pruning."""
import numpy as np

from pipeline.voidcells.graph import (branch_vectors, canonical_contacts, find_crossings, prune_graph,
                                      resolve_crossings)

from ._packings import contacts, random_packing, square_lattice


class TestCanonicalContacts:
    def test_either_orientation_and_duplicates_merge(self):
        i = np.array([0, 1, 2, 3, 3])
        j = np.array([1, 0, 3, 2, 3])
        s = np.array([[0, 0], [0, 0], [1, 0], [-1, 0], [0, 1]])
        p, q, S = canonical_contacts(i, j, s)
        rows = {(a, b, c, d) for a, b, (c, d) in zip(p, q, S)}
        # 0-1 once; 2-3 (+1,0) and 3-2 (-1,0) are the same contact; self image kept once
        assert rows == {(0, 1, 0, 0), (2, 3, 1, 0), (3, 3, 0, 1)}
        assert np.all(p <= q)

    def test_flip_negates_shift_and_self_contacts(self):
        p, q, S = canonical_contacts([5, 4, 4], [2, 4, 4], [[1, -1], [0, 0], [0, -1]])
        assert (p.tolist(), q.tolist(), S.tolist()) == ([2, 4], [5, 4], [[-1, 1], [0, 1]])

    def test_permutation_invariant(self):
        x, r, H, ci, cj, cs = random_packing(60, 3, iters=60)
        a = canonical_contacts(ci, cj, cs)
        rng = np.random.default_rng(1)
        perm = rng.permutation(len(ci))
        flip = rng.random(len(ci)) < 0.5
        i2 = np.where(flip, cj, ci)[perm]
        j2 = np.where(flip, ci, cj)[perm]
        s2 = np.where(flip[:, None], -cs, cs)[perm]
        b = canonical_contacts(i2, j2, s2)
        for u, v in zip(a, b):
            np.testing.assert_array_equal(u, v)


class TestFindCrossings:
    def _square_with_diagonals(self):
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        # both diagonals of the square with lower-left corner particle 0 (at (.5,.5))
        # particles: index = i * 4 + j  -> 0:(0,0) 5:(1,1) 1:(0,1) 4:(1,0)
        ci = np.r_[ci, 0, 1]
        cj = np.r_[cj, 5, 4]
        cs = np.r_[cs, [[0, 0], [0, 0]]]
        return x, r, H, ci, cj, cs

    def test_detects_crossing_diagonals(self):
        x, r, H, ci, cj, cs = self._square_with_diagonals()
        p, q, S = canonical_contacts(ci, cj, cs)
        pairs = find_crossings(x, H, p, q, S)
        assert len(pairs) == 1
        e1, e2 = pairs[0]
        assert {(p[e1], q[e1]), (p[e2], q[e2])} == {(0, 5), (1, 4)}

    def test_detects_crossing_through_the_boundary(self):
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        # diagonals of the square between corners 12:(3,0), 0:(0,0)+H e1, 13:(3,1), 1:(0,1)+H e1
        ci = np.r_[ci, 12, 13]
        cj = np.r_[cj, 1, 0]
        cs = np.r_[cs, [[1, 0], [1, 0]]]
        p, q, S = canonical_contacts(ci, cj, cs)
        assert len(find_crossings(x, H, p, q, S)) == 1

    def test_random_dense_packing_has_no_crossings(self):
        x, r, H, ci, cj, cs = random_packing(150, 0)
        p, q, S = canonical_contacts(ci, cj, cs)
        assert len(find_crossings(x, H, p, q, S)) == 0



class TestResolveCrossings:
    def test_resolution_drops_the_smaller_overlap(self):
        x, r, H, ci, cj, cs = TestFindCrossings._square_with_diagonals(None)
        r = r.copy()
        r[1] = 0.53  # diagonal 1-4 now has the larger overlap: 0-5 must go
        p, q, S = canonical_contacts(ci, cj, cs)
        alive, n = resolve_crossings(x, r, H, p, q, S)
        assert n == 1
        gone = [(a, b) for a, b, k in zip(p, q, alive) if not k]
        assert gone == [(0, 5)]
        r[1] = 0.51
        r[0] = 0.53  # now 0-5 has the larger overlap: 1-4 goes
        alive, n = resolve_crossings(x, r, H, p, q, S)
        assert n == 1 and [(a, b) for a, b, k in zip(p, q, alive) if not k] == [(1, 4)]

    def test_a_tie_drops_the_larger_canonical_index(self):
        """Equal radii: the two diagonals have the same overlap; of (0, 5) and (1, 4), canonically sorted in that
        order, (1, 4) has the larger index and goes. Numbered the other way round, the other diagonal goes."""
        x, r, H, ci, cj, cs = TestFindCrossings._square_with_diagonals(None)
        p, q, S = canonical_contacts(ci, cj, cs)
        b = branch_vectors(x, H, p, q, S)
        pair = [k for k, (a, c) in enumerate(zip(p, q)) if (a, c) in ((0, 5), (1, 4))]
        overlaps = r[p[pair]] + r[q[pair]] - np.hypot(b[pair, 0], b[pair, 1])
        assert overlaps[0] == overlaps[1]  # an exact tie
        alive, n = resolve_crossings(x, r, H, p, q, S)
        assert n == 1 and [(a, c) for a, c, k in zip(p, q, alive) if not k] == [(1, 4)]
        swap = np.arange(len(x))
        swap[[0, 1]] = [1, 0]  # discs 0 and 1 trade numbers: the diagonals become (1, 5) and (0, 4)
        inv = np.argsort(swap)
        p2, q2, S2 = canonical_contacts(swap[ci], swap[cj], cs)
        alive, n = resolve_crossings(x[inv], r[inv], H, p2, q2, S2)
        assert n == 1 and [(a, c) for a, c, k in zip(p2, q2, alive) if not k] == [(1, 5)]

    def test_no_crossings_keeps_everything(self):
        x, r, H, ci, cj, cs = random_packing(150, 1)
        p, q, S = canonical_contacts(ci, cj, cs)
        alive, n = resolve_crossings(x, r, H, p, q, S)
        assert n == 0 and alive.all()

    def test_one_contact_crossing_two_others(self):
        # a long contact 0-5 crossing 1-4 is dropped once even if it crosses another
        x, r, H = square_lattice(4, 4)
        ci, cj, cs = contacts(x, r, H)
        ci, cj, cs = np.r_[ci, 0, 1, 5], np.r_[cj, 9, 4, 8], np.r_[cs, [[0, 0]] * 3]
        r = r.copy()
        r[0] = 0.4  # 0-9 (length sqrt(5)) has by far the smallest overlap
        p, q, S = canonical_contacts(ci, cj, cs)
        assert len(find_crossings(x, H, p, q, S)) == 3  # 0-9 crosses 1-4, 4-5 and 5-8
        alive, n = resolve_crossings(x, r, H, p, q, S)
        assert n == 1 and [(a, b) for a, b, k in zip(p, q, alive) if not k] == [(0, 9)]


class TestPruneGraph:
    def test_rattler_pendant_chain_and_small_component(self):
        # a ring 0-1-2-3-0 with a chain 3-4-5 attached, an isolated 6, a triangle 7-8-9
        ei = np.array([0, 1, 2, 0, 3, 4, 7, 8, 7])
        ej = np.array([1, 2, 3, 3, 4, 5, 8, 9, 9])
        node, edge, c = prune_graph(10, ei, ej)
        assert c == {"n_rattlers": 1, "n_pendants": 2, "n_outside_largest_component": 3}
        assert np.flatnonzero(node).tolist() == [0, 1, 2, 3]
        assert edge.tolist() == [True] * 4 + [False] * 5

    def test_tree_is_pruned_away_completely(self):
        node, edge, c = prune_graph(4, np.array([0, 0, 0]), np.array([1, 2, 3]))
        assert not node.any() and not edge.any()
        assert c["n_pendants"] == 4

    def test_kept_graph_has_min_degree_two(self):
        x, r, H, ci, cj, cs = random_packing(150, 2)
        p, q, S = canonical_contacts(ci, cj, cs)
        node, edge, c = prune_graph(len(x), p, q)
        deg = np.bincount(p[edge], minlength=len(x)) + np.bincount(q[edge], minlength=len(x))
        assert deg[node].min() >= 2 and deg[~node].max(initial=0) == 0
        assert c["n_rattlers"] + c["n_pendants"] + c["n_outside_largest_component"] \
            == len(x) - node.sum()

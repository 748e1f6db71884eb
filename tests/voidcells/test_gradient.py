"""Tests of pipeline.voidcells.gradient: exact identities of the void-cell gradient."""
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.voidcells import cell_velocity_gradient, extract_void_cells, velocity_gradients

from ._packings import contacts, random_packing, square_lattice, wrap
from .test_faces import four_disc_cell

SETTINGS = settings(max_examples=15, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
matrix = st.lists(st.floats(-1e-2, 1e-2, allow_nan=False), min_size=4, max_size=4).map(
    lambda v: np.array(v).reshape(2, 2))


def sheared_packing(seed=3):
    x, r, H, ci, cj, cs = random_packing(120, seed, shear=0.35, iters=100)
    return x, r, H, extract_void_cells(x, r, H, ci, cj, cs)


class TestVelocityGradients:
    def test_four_disc_cell_by_hand(self):
        """Move disc 0 alone by d.  For an a x b rectangle in which disc 0 sits at the
        corner with signs (sx, sy) (-1 = left/bottom), only the two edges at that corner
        contribute: Lbar = 1/(ab) 1/2 d (x) J(X_next - X_prev) = 1/2 d (x) (sx/a, sy/b)."""
        a, b = 1.0, 1.5
        x, r, H, ci, cj, cs = four_disc_cell(a, b)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        d = np.array([0.03, -0.02])
        du = np.zeros((4, 2))
        du[0] = d
        L = velocity_gradients(c, x, H, du, np.zeros((2, 2)))
        x0 = x[0]
        for f in range(4):
            # where is disc 0 relative to this cell's centroid (periodic)?
            rel = x0 - c.centroid[f]
            rel -= np.round(rel / np.diag(H)) * np.diag(H)
            sx, sy = np.sign(rel)
            expect = 0.5 * np.outer(d, [sx / a, sy / b])
            np.testing.assert_allclose(L[f], expect, atol=1e-15)
        # the four corners are all different
        assert len({tuple(np.sign(L[f][0]).tolist()) for f in range(4)}) == 4

    @SETTINGS
    @given(L=matrix)
    def test_patch_test_on_a_sheared_cell(self, L):
        x, r, H, c = sheared_packing()
        crossing = np.array([np.any(c.vertex_shifts[c.offsets[f]:c.offsets[f + 1]] != 0)
                             for f in range(c.n_faces)])
        assert crossing.sum() > 5  # boundary-crossing cells are part of the test
        Lb = velocity_gradients(c, x, H, x @ L.T, L @ H)
        np.testing.assert_allclose(Lb, np.broadcast_to(L, Lb.shape), atol=1e-13)

    def test_patch_test_needs_the_cell_increment(self):
        """Leaving dH S_k out breaks exactly the boundary-crossing cells."""
        x, r, H, c = sheared_packing()
        L = np.array([[1e-3, 2e-3], [-5e-4, -2e-3]])
        Lb = velocity_gradients(c, x, H, x @ L.T, np.zeros((2, 2)))
        crossing = np.array([np.any(c.vertex_shifts[c.offsets[f]:c.offsets[f + 1]] != 0)
                             for f in range(c.n_faces)])
        ok = np.all(np.isclose(Lb, L, atol=1e-12), axis=(1, 2))
        np.testing.assert_array_equal(ok, ~crossing)

    @SETTINGS
    @given(t=st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
    def test_uniform_translation_gives_zero(self, t):
        x, r, H, c = sheared_packing()
        Lb = velocity_gradients(c, x, H, np.broadcast_to(np.array(t), x.shape), np.zeros((2, 2)))
        np.testing.assert_allclose(Lb, 0, atol=1e-13)

    @SETTINGS
    @given(seed=st.integers(0, 10_000), L=matrix, shear=st.sampled_from([0.0, 0.3]))
    def test_sum_rule_with_non_affine_displacements(self, seed, L, shear):
        x, r, H, ci, cj, cs = random_packing(120, seed % 5, shear=shear, iters=100)
        c = extract_void_cells(x, r, H, ci, cj, cs)
        rng = np.random.default_rng(seed)
        du = x @ L.T + 1e-3 * rng.standard_normal(x.shape)
        dH = L @ H + 1e-3 * rng.standard_normal((2, 2))
        Lb = velocity_gradients(c, x, H, du, dH)
        lhs = (c.area[:, None, None] * Lb).sum(0)
        rhs = np.linalg.det(H) * cell_velocity_gradient(H, dH)
        np.testing.assert_allclose(lhs, rhs, atol=1e-12 * np.abs(np.linalg.det(H)))

    def test_square_lattice_bilinear_field(self):
        """Non-affine but exactly computable: u = (0, alpha x y) on a square lattice with
        integer coordinates; for a unit square with lower-left corner (i, j) the contour
        integral of the edge-linear field gives d u_2/dx = alpha (j + 1/2),
        d u_2/dy = alpha (i + 1/2)."""
        x, r, H = square_lattice(4, 4)
        x = x - 0.5  # particles at integer coordinates 0..3
        x = wrap(x, H)
        c = extract_void_cells(x, r, H, *contacts(x, r, H))
        alpha = 1e-3
        # periodic interior: only the cells not crossing the boundary have a smooth field
        du = np.column_stack([np.zeros(len(x)), alpha * x[:, 0] * x[:, 1]])
        Lb = velocity_gradients(c, x, H, du, np.zeros((2, 2)))
        for f in range(c.n_faces):
            if np.any(c.vertex_shifts[c.offsets[f]:c.offsets[f + 1]] != 0):
                continue
            i, j = np.floor(c.centroid[f])
            np.testing.assert_allclose(Lb[f], [[0, 0], [alpha * (j + .5), alpha * (i + .5)]],
                                       atol=1e-15)

    def test_shape_checks(self):
        x, r, H, ci, cj, cs = four_disc_cell()
        c = extract_void_cells(x, r, H, ci, cj, cs)
        with pytest.raises(ValueError):
            velocity_gradients(c, x, H, np.zeros((3, 2)), np.zeros((2, 2)))

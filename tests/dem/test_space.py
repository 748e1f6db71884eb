import numpy as np
from hypothesis import given, settings, strategies as st

from pipeline.dem import space


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=2, max_size=20), st.floats(-0.5, 0.5))
def test_wrap_roundtrip(vals, shear):
    s = np.array(vals[: len(vals) // 2 * 2]).reshape(-1, 2)
    sw, k = space.wrap(s)
    assert np.all((sw >= 0) & (sw < 1))
    np.testing.assert_allclose(sw + k, s, atol=1e-12)
    H = np.array([[2.0, shear], [0.0, 1.5]])
    x = space.to_cartesian(s, H)
    np.testing.assert_allclose(space.to_reduced(x, H), s, atol=1e-12)
    np.testing.assert_allclose(space.unwrapped(sw, k, H), x, atol=1e-12)


def test_wrap_tiny_negative():
    sw, k = space.wrap(np.array([[-1e-20, 0.5]]))
    assert sw[0, 0] == 0.0 and k[0, 0] == 0 and 0 <= sw[0, 1] < 1


def test_branch_and_image_shift():
    H = np.array([[1.0, 0.2], [0.0, 1.0]])
    sp = np.array([0.95, 0.5])
    sq = np.array([0.05, 0.5])
    S = space.image_shift(sp, sq)
    assert tuple(S) == (1, 0)
    np.testing.assert_allclose(space.branch(sp, sq, S, H), [0.1, 0.0], atol=1e-14)


def test_face_heights_and_velocity_gradient():
    H = np.array([[2.0, 1.0], [0.0, 1.0]])
    h = space.face_heights(H)
    np.testing.assert_allclose(h, [2.0 / np.sqrt(2.0), 1.0])
    np.testing.assert_allclose(space.face_heights_nb(H), h)
    np.testing.assert_allclose(space.inv2(H), np.linalg.inv(H))
    Hdot = np.diag([-0.1, 0.2])
    np.testing.assert_allclose(space.velocity_gradient(H, Hdot) @ H, Hdot)

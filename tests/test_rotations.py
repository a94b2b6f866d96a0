"""lighthouse/rotations.py against its reference, scipy's Rotation (property tests)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from lighthouse.rotations import (align_vectors, euler_to_matrix, exp_so3, log_so3,
                                  matrix_to_euler, matrix_to_quat, octahedral_group,
                                  quat_to_matrix)

finite = st.floats(-1.0, 1.0, allow_nan=False)
quats = arrays(float, (4,), elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
quat_stacks = st.integers(1, 6).flatmap(
    lambda n: arrays(float, (n, 4), elements=finite).filter(
        lambda q: np.all(np.linalg.norm(q, axis=1) > 1e-3)))
# rotation vectors of every size: near 0, ordinary, and within a hair of pi
angles = st.one_of(st.floats(0.0, 1e-6), st.floats(0.0, np.pi), st.floats(np.pi - 1e-6, np.pi))
axes = arrays(float, (3,), elements=finite).filter(lambda v: np.linalg.norm(v) > 1e-3)
vectors = arrays(float, (3,), elements=st.floats(-10.0, 10.0, allow_nan=False)).filter(
    lambda v: np.linalg.norm(v) > 1e-3)


def _w_first(r: Rotation) -> np.ndarray:
    q = r.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


@given(quat_stacks)
def test_quaternion_to_matrix_is_scipys(q):
    np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q[:, [1, 2, 3, 0]])
                               .as_matrix(), atol=1e-14)


@given(quat_stacks)
def test_matrix_to_quaternion_is_scipys_with_w_non_negative(q):
    m = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    got = matrix_to_quat(m)
    assert np.all(got[:, 0] >= 0)
    want = _w_first(Rotation.from_matrix(m))
    # at w = 0, q and -q are both w >= 0: the same rotation either way
    sign = np.where(np.sum(got * want, axis=1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(got, sign * want, atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(got), m, atol=1e-14)


@given(axes, angles)
def test_rotation_vector_round_trip_is_scipys(axis, angle):
    phi = axis / np.linalg.norm(axis) * angle
    m = exp_so3(phi)
    np.testing.assert_allclose(m, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    back = log_so3(m)
    want = Rotation.from_matrix(m).as_rotvec()
    # one rotation (scalar math) and a stack of them (array math) agree
    np.testing.assert_allclose(exp_so3(phi[None])[0], m, atol=1e-15)
    np.testing.assert_allclose(log_so3(m[None])[0], back, atol=1e-14)
    if angle > np.pi - 1e-5:   # at pi, phi and -phi are the same rotation
        assert np.allclose(back, want, atol=1e-7) or np.allclose(back, -want, atol=1e-7)
    else:
        np.testing.assert_allclose(back, want, atol=1e-14)
        np.testing.assert_allclose(back, phi, atol=1e-13)


def test_stacks_of_rotation_vectors():
    phi = Rotation.random(50, random_state=3).as_rotvec().reshape(5, 10, 3)
    m = exp_so3(phi)
    assert m.shape == (5, 10, 3, 3)
    np.testing.assert_allclose(m.reshape(-1, 3, 3), Rotation.from_rotvec(phi.reshape(-1, 3))
                               .as_matrix(), atol=1e-14)
    np.testing.assert_allclose(log_so3(m), phi, atol=1e-13)


@given(arrays(float, (3,), elements=st.floats(-3.0, 3.0, allow_nan=False)))
def test_euler_angles_are_scipys_xyz(e):
    m = euler_to_matrix(*e)
    np.testing.assert_allclose(m, Rotation.from_euler("xyz", e).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(euler_to_matrix(*matrix_to_euler(m)), m, atol=1e-12)


@settings(max_examples=60)
@given(st.integers(3, 8), st.integers(0, 2 ** 32 - 1))
def test_kabsch_is_scipys_align_vectors(n, seed):
    rng = np.random.default_rng(seed)
    b = rng.normal(size=(n, 3))
    r = Rotation.random(random_state=seed)
    a = r.apply(b) + rng.normal(0.0, 0.05, (n, 3))
    want = Rotation.align_vectors(a, b)[0].as_matrix()
    np.testing.assert_allclose(align_vectors(a, b), want, atol=1e-12)


def test_kabsch_never_returns_a_reflection():
    b = np.random.default_rng(5).normal(size=(6, 3))
    a = b * [1.0, 1.0, -1.0]            # a mirror image: the best orthogonal fit is a reflection
    m = align_vectors(a, b)
    assert np.linalg.det(m) == pytest.approx(1.0)
    np.testing.assert_allclose(m, Rotation.align_vectors(a, b)[0].as_matrix(), atol=1e-12)


@given(vectors, vectors)
def test_one_pair_is_scipys_smallest_rotation(a, b):
    want = Rotation.align_vectors(a[None], b[None])[0].as_matrix()
    got = align_vectors(a[None], b[None])
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(got @ (b / np.linalg.norm(b)), a / np.linalg.norm(a), atol=1e-9)


@pytest.mark.parametrize("v", [[1.0, 0, 0], [0, 2.0, 0], [0.3, -0.4, 1.2]])
def test_one_pair_opposite_or_equal(v):
    v = np.array(v)
    for a, b in ((v, -v), (v, 3 * v)):
        want = Rotation.align_vectors(a[None], b[None])[0].as_matrix()
        np.testing.assert_allclose(align_vectors(a[None], b[None]), want, atol=1e-12)
    with pytest.raises(ValueError):
        align_vectors(np.zeros((1, 3)), v[None])


def test_cube_group_is_scipys():
    got = octahedral_group()
    want = Rotation.create_group("O").as_matrix()
    assert got.shape == (24, 3, 3)
    # the same 24 rotations (each of ours is one of scipy's, and all are distinct)
    d = np.abs(got[:, None] - want[None]).reshape(24, 24, -1).max(axis=2)
    assert np.all(d.min(axis=1) < 1e-12)
    assert len(set(np.argmin(d, axis=1))) == 24

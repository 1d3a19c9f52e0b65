"""LQR design and linearization against closed forms (sitl/lqr.py), and the eq 40 path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.lqr import LqrError, augment_integral, discretize, dlqr, linearize, lqr
from vision.reference_path import ReferencePathError, docking_path, docking_path_extrema


@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (4.0, 0.25), (0.3, 7.0)])
def test_scalar_integrator_closed_form(q: float, r: float) -> None:
    # xdot = u: the Riccati equation -S^2 / R + Q = 0 gives S = sqrt(Q R), K = S / R.
    sol = lqr([[0.0]], [[1.0]], [[q]], [[r]])
    S = np.sqrt(q * r)
    assert sol.S[0, 0] == pytest.approx(S, rel=1e-10)
    assert sol.K[0, 0] == pytest.approx(S / r, rel=1e-10)
    assert sol.poles[0].real == pytest.approx(-S / r, rel=1e-10)


def test_double_integrator_closed_form() -> None:
    # xddot = u, Q = diag(1, 0), R = 1: K = [1, sqrt(2)].
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    sol = lqr(A, B, np.diag([1.0, 0.0]), [[1.0]])
    np.testing.assert_allclose(sol.K, [[1.0, np.sqrt(2.0)]], rtol=1e-10)


def test_riccati_residual_random_system() -> None:
    rng = np.random.default_rng(0)
    n, m = 6, 3
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    N = 0.05 * rng.normal(size=(n, m))
    sol = lqr(A, B, Q, R, N)
    S = sol.S
    res = A.T @ S + S @ A - (S @ B + N) @ np.linalg.solve(R, B.T @ S + N.T) + Q
    assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(S))
    assert np.all(sol.poles.real < 0.0)


def test_discrete_riccati_residual_and_stability() -> None:
    rng = np.random.default_rng(1)
    A, B = discretize(rng.normal(size=(4, 4)), rng.normal(size=(4, 2)), 1.0 / 120.0)
    Q, R = np.eye(4), np.eye(2)
    sol = dlqr(A, B, Q, R)
    S = sol.S
    res = A.T @ S @ A - S - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A) + Q
    assert np.max(np.abs(res)) < 1e-8 * np.max(np.abs(S))
    assert np.all(np.abs(sol.poles) < 1.0)


def test_discretize_integrator() -> None:
    Ad, Bd = discretize([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], 0.5)
    np.testing.assert_allclose(Ad, [[1.0, 0.5], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[0.125], [0.5]], atol=1e-14)


def test_augment_integral_structure() -> None:
    A = np.array([[0.0, 1.0], [-2.0, -3.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    Aa, Ba = augment_integral(A, B, C)
    assert Aa.shape == (3, 3) and Ba.shape == (3, 1)
    np.testing.assert_array_equal(Aa[2, :2], C[0])
    np.testing.assert_array_equal(Aa[:2, :2], A)
    assert Ba[2, 0] == 0.0
    # with the integral weighted, the loop has a pole for the integral state and is stable
    sol = lqr(Aa, Ba, np.diag([1.0, 0.0, 10.0]), [[1.0]])
    assert np.all(sol.poles.real < 0.0)


def test_linearize_matches_analytic_pendulum() -> None:
    # xdot = [w, -g/l sin(th) - c w + u / (m l^2)] about th0 = 0.3 rad
    g, ell, c, mass = 9.81, 2.0, 0.4, 3.0

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.array([x[1], -g / ell * np.sin(x[0]) - c * x[1] + u[0] / (mass * ell**2)])

    th0 = 0.3
    A, B = linearize(f, [th0, 0.0], [0.0], dx=[1e-4, 1e-4], du=[1e-3])
    np.testing.assert_allclose(A, [[0.0, 1.0], [-g / ell * np.cos(th0), -c]], atol=1e-7)
    np.testing.assert_allclose(B, [[0.0], [1.0 / (mass * ell**2)]], atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"A": np.ones((2, 3))}, "A must be square"),
        ({"B": np.ones((3, 1))}, "B must have shape"),
        ({"Q": np.array([[1.0, 1.0], [0.0, 1.0]])}, "Q must be symmetric"),
        ({"Q": -np.eye(2)}, "Q must be positive semidefinite"),
        ({"R": [[0.0]]}, "R must be positive definite"),
        ({"R": [[np.nan]]}, "R must be finite"),
        ({"N": np.ones((3, 1))}, "N must have shape"),
    ],
)
def test_bad_inputs_named(kwargs: dict[str, np.ndarray], fragment: str) -> None:
    args = {"A": np.zeros((2, 2)), "B": np.array([[0.0], [1.0]]), "Q": np.eye(2), "R": [[1.0]]}
    args.update(kwargs)
    with pytest.raises(LqrError, match=fragment):
        lqr(**args)


def test_unstabilizable_raises() -> None:
    # an unstable mode that the input cannot reach
    with pytest.raises(LqrError, match="Riccati"):
        lqr(np.diag([1.0, -1.0]), [[0.0], [1.0]], np.eye(2), [[1.0]])


def test_linearize_bad_steps() -> None:
    with pytest.raises(LqrError, match="dx must be positive"):
        linearize(lambda x, u: x, [0.0], [0.0], dx=[0.0], du=[1.0])
    with pytest.raises(LqrError, match="must return shape"):
        linearize(lambda x, u: np.zeros(2), [0.0], [0.0], dx=[1.0], du=[1.0])


def test_docking_path_boundary_conditions() -> None:
    BR0 = np.array([50.0, 0.0, 10.0])
    t_f = 30.0
    t = np.array([0.0, t_f / 2, t_f, t_f + 5.0, -1.0])
    p, v, a = docking_path(t, BR0, t_f)
    np.testing.assert_allclose(p[0], BR0)
    np.testing.assert_allclose(p[1], BR0 / 2)
    np.testing.assert_allclose(p[2], 0.0, atol=1e-12)
    np.testing.assert_allclose(p[3], 0.0, atol=1e-12)
    np.testing.assert_allclose(p[4], BR0)
    np.testing.assert_allclose(v[[0, 2, 3, 4]], 0.0, atol=1e-12)
    v_max, acc_max = docking_path_extrema(BR0, t_f)
    np.testing.assert_allclose(v[1], v_max)  # eq 42 at t_f / 2
    tt = np.linspace(1e-6, t_f - 1e-6, 2001)
    _, vv, aa = docking_path(tt, BR0, t_f)
    np.testing.assert_allclose(np.max(np.abs(aa), axis=0), acc_max, rtol=1e-3)
    # straight line (eq 41): z / x constant
    pp, _, _ = docking_path(tt, BR0, t_f)
    np.testing.assert_allclose(pp[:, 2] / pp[:, 0], BR0[2] / BR0[0], rtol=1e-9)
    # derivatives agree with finite differences of the position
    np.testing.assert_allclose(np.gradient(pp[:, 0], tt)[5:-5], vv[5:-5, 0], rtol=1e-4)


def test_docking_path_at_one_time_equals_the_array_path_bit_for_bit() -> None:
    """The guidance's scalar calls take the plain-float path: the same numbers."""
    rng = np.random.default_rng(3)
    for _ in range(2000):
        t_f, b = float(rng.uniform(1.0, 60.0)), rng.normal(size=3) * 10.0
        for t in (float(rng.uniform(-5.0, 70.0)), 0.0, t_f, t_f / 2, 7):
            one = docking_path(t, b, t_f)
            many = docking_path(np.array([t], dtype=np.float64), b, t_f)
            for x, y in zip(one, many, strict=True):
                assert x.shape == (1, 3)
                np.testing.assert_array_equal(x, y)
    with pytest.raises(ReferencePathError, match="finite"):
        docking_path(math.nan, [1.0, 0.0, 0.0], 30.0)


def test_docking_path_bad_input() -> None:
    with pytest.raises(ReferencePathError, match="t_f"):
        docking_path(0.0, [1.0, 0.0, 0.0], 0.0)
    with pytest.raises(ReferencePathError, match="BR0"):
        docking_path(0.0, [1.0, np.nan, 0.0], 30.0)

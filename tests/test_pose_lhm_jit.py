"""LHM's compiled sums (vision.pose_lhm_jit) against the numpy formulas of eq 19-22."""

from __future__ import annotations

import numpy as np
from fresh_process import run_in_fresh_process

from vision.camera import PinholeCamera
from vision.geometry import rotation_from_euler
from vision.pose_lhm import lhm_pose, load_kernels
from vision.pose_lhm_jit import lhm_sums


def numpy_sums(Pc: np.ndarray, uv: np.ndarray, f: float) -> tuple[np.ndarray, ...]:
    """The same sums as whole-array numpy (the estimator's code before it was compiled)."""
    n = len(Pc)
    h = np.column_stack([np.full(n, f), uv])
    V = h[:, :, None] * h[:, None, :] / np.einsum("ij,ij->i", h, h)[:, None, None]
    U = np.eye(3) - V  # (n, 3, 3)
    UP = np.einsum("jed,jb->edb", U, Pc).reshape(3, 9)
    KU = np.einsum("jcd,ja,jb->cadb", U, Pc, Pc).reshape(9, 9)
    mQ = np.linalg.solve(U.sum(axis=0), UP)
    return mQ, UP, KU, KU - UP.T @ mQ


def test_sums_equal_the_numpy_formulas() -> None:
    rng = np.random.default_rng(4)
    for _ in range(300):
        n = int(rng.integers(5, 25))
        Pc = rng.normal(size=(n, 3)) * rng.uniform(0.5, 20.0)
        Pc -= Pc.mean(axis=0)
        uv, f = rng.normal(size=(n, 2)) * 150.0, float(rng.uniform(300.0, 900.0))
        for got, want in zip(lhm_sums(Pc, uv, f), numpy_sums(Pc, uv, f), strict=True):
            assert got.shape == want.shape
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_a_single_line_of_sight_gives_nan_not_an_error() -> None:
    """Every point on one line of sight: sum U_j is singular, the translation undefined."""
    rng = np.random.default_rng(5)
    Pc = rng.normal(size=(6, 3))
    mQ, UP, KU, H = lhm_sums(Pc - Pc.mean(axis=0), np.zeros((6, 2)), 500.0)
    assert np.isnan(mQ).all() and np.isnan(H).all() and np.isfinite(KU).all()


def test_load_kernels_compiles_what_the_chain_needs() -> None:
    """After load_kernels, a solve as the chain makes it (unmatched rows, a warm start)
    compiles nothing more. In a new process, as for the corner kernels."""
    run_in_fresh_process("test_pose_lhm_jit", "_check_load_kernels")


def _check_load_kernels() -> None:
    load_kernels()
    before = len(lhm_sums.signatures)
    rng = np.random.default_rng(6)
    points = rng.normal(size=(12, 3)) * 8.0
    camera = PinholeCamera(500.0, 640, 480)
    R, t = rotation_from_euler(0.05, -0.4, 0.02), np.array([35.0, 0.0, 5.0])
    pixels = camera.project(points @ R.T + t)
    pixels[[1, 7]] = np.nan
    assert lhm_pose(points, pixels, camera, (R, t)).converged
    assert len(lhm_sums.signatures) == before

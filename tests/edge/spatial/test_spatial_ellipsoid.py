"""Minimum-volume enclosing ellipsoid: contains every point; volume within 1% of a log-det SDP."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from progvlm.edge.spatial.ellipsoid import enclosing_ellipsoid, mahalanobis_sq, volume
from scipy.spatial import ConvexHull


def _cvxpy_mvee_volume(points: np.ndarray) -> float:
    """Independent solver: max log det A s.t. ‖A p + b‖ ≤ 1; volume (4/3)π / det A."""
    A = cp.Variable((3, 3), PSD=True)
    b = cp.Variable(3)
    cons = [cp.norm(A @ p + b) <= 1 for p in points]
    cp.Problem(cp.Maximize(cp.log_det(A)), cons).solve(solver=cp.CLARABEL)
    return float(4.0 / 3.0 * np.pi / np.linalg.det(A.value))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mvee_contains_points_and_matches_sdp_volume(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    pts = (rng.normal(size=(400, 3)) * [0.05, 0.012, 0.004]) @ R.T + rng.uniform(-1, 1, 3)
    ell = enclosing_ellipsoid(pts, tol=1e-4)
    assert mahalanobis_sq(pts, ell.center, ell.shape).max() <= 1.0 + 1e-9
    ratio = volume(ell.shape) / _cvxpy_mvee_volume(pts[ConvexHull(pts).vertices])  # the hull: fewer constraints
    assert 0.99 <= ratio <= 1.01


def test_flat_and_tiny_sets_get_a_floor() -> None:
    rng = np.random.default_rng(3)
    flat = np.column_stack([rng.uniform(0, 0.02, 200), rng.uniform(0, 0.01, 200), np.zeros(200)])
    ell = enclosing_ellipsoid(flat, tol=1e-3, min_semi_axis_m=0.0005)
    assert mahalanobis_sq(flat, ell.center, ell.shape).max() <= 1.0 + 1e-9
    assert np.linalg.eigvalsh(ell.shape)[0] >= 0.0005**2 * (1 - 1e-9)
    one = enclosing_ellipsoid(np.array([[0.1, 0.2, 0.3]]), min_semi_axis_m=0.002)
    assert np.allclose(one.center, [0.1, 0.2, 0.3], atol=1e-9)


def _reference_khachiyan(P: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Plain Khachiyan (towards steps only, uniform start, no updates or elimination), numpy."""
    n = len(P)
    Q = np.column_stack([P, np.ones(n)])
    u = np.full(n, 1.0 / n)
    for _ in range(200_000):
        M = np.einsum("ij,ij->i", Q @ np.linalg.inv(Q.T @ (Q * u[:, None])), Q)
        j = int(M.argmax())
        if M[j] / 4.0 - 1.0 <= tol:
            break
        beta = (M[j] - 4.0) / (4.0 * (M[j] - 1.0))
        u *= 1.0 - beta
        u[j] += beta
    c = u @ P
    S = 3.0 * ((P * u[:, None]).T @ P - np.outer(c, c))
    return c, S * mahalanobis_sq(P, c, S).max()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_solver_agrees_with_plain_khachiyan_and_keeps_its_gap(seed: int) -> None:
    """The compiled solver (away steps, rank-one updates re-anchored every 64 steps, elimination of
    points off the optimum's support) against the textbook iteration, both near the optimum."""
    from progvlm.edge.spatial.ellipsoid import khachiyan

    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(300 + 300 * seed, 3)) * [0.03, 0.01, 0.005] + rng.uniform(-1, 1, 3)
    ell = khachiyan(pts, tol=1e-6)
    assert ell.iterations > 64 and ell.gap <= 1e-6  # the re-anchor ran and the gap was met
    c, S = _reference_khachiyan(pts[ConvexHull(pts).vertices], 1e-4)  # the same MVEE, fewer points
    assert np.allclose(ell.center, c, atol=2e-4 * 0.03) and np.allclose(ell.shape, S, rtol=0, atol=2e-4 * np.abs(S).max())
    assert mahalanobis_sq(pts, ell.center, ell.shape).max() <= 1.0 + 1e-9
    # the away steps need weight to take away; on a regular simplex the answer is known
    simplex = np.array([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    tet = khachiyan(np.vstack([simplex, 0.1 * rng.normal(size=(50, 3))]), tol=1e-9)
    assert np.allclose(tet.center, 0.0, atol=1e-6) and np.allclose(tet.shape, 3.0 * np.eye(3), atol=1e-5)


def test_solver_refuses_too_few_points_or_another_dimension() -> None:
    from progvlm.edge.spatial.ellipsoid import khachiyan

    with pytest.raises(ValueError, match="at least 4"):
        khachiyan(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        khachiyan(np.zeros((10, 2)))


def test_closed_form_eigenvalues_and_compiled_mahalanobis_match_numpy() -> None:
    from progvlm.edge.spatial.ellipsoid import eigvals_sym_3x3

    rng = np.random.default_rng(5)
    for k in range(200):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        lam = np.sort(rng.uniform(1e-8, 1e-3, 3)) if k % 4 else np.array([2e-6, 2e-6, 2e-6 + 1e-6 * (k % 8 == 0)])
        S = (R * lam) @ R.T
        S = 0.5 * (S + S.T)
        pts = rng.normal(size=(20, 3)) * 0.01
        diff = pts - pts[0]
        assert np.allclose(mahalanobis_sq(pts, pts[0], S), np.einsum("ij,ij->i", diff @ np.linalg.inv(S), diff), rtol=1e-9)
        # The trigonometric form keeps ~half the digits where two eigenvalues coincide: 1e-7 of the largest.
        assert np.allclose(eigvals_sym_3x3(S), np.linalg.eigvalsh(S), rtol=0.0, atol=1e-7 * lam.max())
        assert np.allclose(eigvals_sym_3x3(S), np.linalg.eigvalsh(S), rtol=1e-7) or k % 4 == 0
    with pytest.raises(np.linalg.LinAlgError):
        mahalanobis_sq(np.ones((2, 3)), np.zeros(3), np.zeros((3, 3)))

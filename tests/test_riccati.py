"""P of the Riccati-like inequality (47): solved as an equality, and the printed P checked."""
from __future__ import annotations

import numpy as np
import pytest

from controller.riccati import (
    block_max_eigenvalues,
    closed_loop_matrices,
    effective_input_weight,
    riccati_lhs,
    solve_p,
)
from hil.build import p_matrix, riccati_check, riccati_weights

# Section IV.
K = np.array([[20.51, 45.71], [30.01, 1.16], [1.02, 60.42], [45.01, 50.16]])
RHO, NU = 0.9, 0.1
Q = 0.01 * np.eye(8)
R = 0.1 * RHO**2 * np.eye(4)


def test_closed_loop_matrices_are_the_printed_blocks():
    A, B = closed_loop_matrices(K)
    for q in range(4):
        block = A[2 * q: 2 * q + 2, 2 * q: 2 * q + 2]
        np.testing.assert_array_equal(block, [[0.0, 1.0], [-K[q, 0], -K[q, 1]]])
    off_diagonal = A.copy()
    for q in range(4):
        off_diagonal[2 * q: 2 * q + 2, 2 * q: 2 * q + 2] = 0.0
    np.testing.assert_array_equal(off_diagonal, 0.0)
    expected_B = np.zeros((8, 4))
    expected_B[[1, 3, 5, 7], [0, 1, 2, 3]] = 1.0
    np.testing.assert_array_equal(B, expected_B)
    assert np.all(np.linalg.eigvals(A).real < 0)  # every A_q is Hurwitz


def test_solved_p_makes_47_an_equality():
    P = solve_p(K, Q, R, RHO, NU)
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0
    lhs = riccati_lhs(P, K, Q, R, RHO, NU)
    assert np.abs(np.linalg.eigvalsh(0.5 * (lhs + lhs.T))).max() < 1e-8


def test_solved_p_block_1_is_the_specs_value():
    P = solve_p(K, Q, R, RHO, NU)
    np.testing.assert_allclose(P[:2, :2], [[0.148, 0.003], [0.003, 0.001]], atol=6e-4)
    # P is block diagonal, as A, B, Q and R are: exactly, since a rounding-level entry off the
    # blocks gives sgn(s) of (45) a sign for a subsystem at rest (solve_p's docstring).
    mask = np.kron(np.eye(4), np.ones((2, 2))) == 0
    np.testing.assert_array_equal(P[mask], 0.0)


def test_solve_p_refuses_weights_that_couple_subsystems():
    coupled = Q.copy()
    coupled[0, 7] = coupled[7, 0] = 0.001
    with pytest.raises(ValueError, match="block diagonal"):
        solve_p(K, coupled, R, RHO, NU)
    with pytest.raises(ValueError, match="R diagonal"):
        solve_p(K, Q, R + 0.001, RHO, NU)


def test_riccati_lhs_by_hand_for_one_block():
    """(47)'s left side for P = I: A + A^T + Q + B (2/rho^2 - 1/R) B^T + nu I, per block."""
    P = np.eye(8)
    lhs = riccati_lhs(P, K, Q, R, RHO, NU)
    r = 0.1 * RHO**2
    k1, k2 = K[0]
    expected = np.array([[0.01 + NU, 1.0 - k1],
                         [1.0 - k1, -2 * k2 + 0.01 + NU + 2 / RHO**2 - 1 / r]])
    np.testing.assert_allclose(lhs[:2, :2], expected, rtol=1e-12)


def test_printed_p_satisfies_47_in_block_1_only(paper_config):
    section = paper_config.adaptive_fuzzy
    assert section.P == "printed"
    P = p_matrix(section)
    np.testing.assert_array_equal(P[:2, :2], [[6.6069, 1.5164], [1.5164, 2.3130]])
    np.testing.assert_array_equal(P[6:, 6:], [[2.7684, 0.6500], [0.6500, 2.4378]])
    K_, Q_, R_ = riccati_weights(section)
    np.testing.assert_array_equal(K_, K)
    np.testing.assert_allclose(R_, R, rtol=1e-15)
    eigenvalues = block_max_eigenvalues(riccati_lhs(P, K_, Q_, R_, section.rho, section.nu))
    assert eigenvalues[0] <= 0.0
    assert all(v > 0.0 for v in eigenvalues[1:])
    assert riccati_check(section) == eigenvalues


def test_solved_preset_satisfies_47_in_every_block(tuned_config):
    assert tuned_config.adaptive_fuzzy.P == "solved"
    assert all(abs(v) < 1e-8 for v in riccati_check(tuned_config.adaptive_fuzzy))


def test_block_max_eigenvalues_reads_each_diagonal_block():
    M = np.zeros((8, 8))
    M[0:2, 0:2] = [[1.0, 0.0], [0.0, -3.0]]
    M[2:4, 2:4] = [[-2.0, 0.0], [0.0, -5.0]]
    M[4:6, 4:6] = [[0.0, 2.0], [2.0, 0.0]]
    M[6:8, 6:8] = [[4.0, 0.0], [0.0, 7.0]]
    M[0, 7] = M[7, 0] = 100.0  # off-block entries are not any block's
    assert block_max_eigenvalues(M) == pytest.approx([1.0, -2.0, 2.0, 7.0])


def test_effective_input_weight():
    R_eff = effective_input_weight(R, RHO)
    np.testing.assert_allclose(R_eff, np.linalg.inv(np.linalg.inv(R) - 2 / RHO**2 * np.eye(4)))
    assert np.linalg.eigvalsh(R_eff).min() > 0


@pytest.mark.parametrize("rho, r", [(1.0, 0.5), (0.9, 0.5 * 0.81), (0.9, 0.5), (0.5, 1.0)])
def test_effective_input_weight_refuses_rho_squared_not_above_2R(rho, r):
    with pytest.raises(ValueError, match="Remark 2"):
        effective_input_weight(r * np.eye(4), rho)
    with pytest.raises(ValueError):
        solve_p(K, Q, r * np.eye(4), rho, NU)

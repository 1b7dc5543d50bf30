"""P for the control law: the Riccati-like inequality (47), solved or checked.

    P A + A^T P + Q + P B (2/rho^2 I - R^-1) B^T P + nu I <= 0                     (47)

with A = diag(A_q), A_q = [[0, 1], [-K_q1, -K_q2]], B = diag([0, 1]^T). Taken as an equality
this is a continuous algebraic Riccati equation with input weight R_eff = (R^-1 - 2/rho^2 I)^-1
(positive definite exactly when Remark 2's condition (64), rho^2 I > 2R, holds) and state
weight Q + nu I; `solve_p` solves it. `riccati_lhs` evaluates the left side of (47) for any P,
so the printed P can be checked: (47) holds where the largest eigenvalue is <= 0.
"""
from __future__ import annotations

import numpy as np


def closed_loop_matrices(K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = diag(A_q) (8x8) with A_q = A_oq - B_q K_q, and B = diag([0, 1]^T) (8x4), eq (40)."""
    A = np.zeros((8, 8))
    B = np.zeros((8, 4))
    for q in range(4):
        A[2 * q, 2 * q + 1] = 1.0
        A[2 * q + 1, 2 * q: 2 * q + 2] = -np.asarray(K[q])
        B[2 * q + 1, q] = 1.0
    return A, B


def effective_input_weight(R: np.ndarray, rho: float) -> np.ndarray:
    """R_eff = (R^-1 - 2/rho^2 I)^-1; raises ValueError unless (64) rho^2 I > 2R holds."""
    M = np.linalg.inv(R) - 2.0 / rho**2 * np.eye(len(R))
    if np.linalg.eigvalsh(0.5 * (M + M.T)).min() <= 0.0:
        raise ValueError(f"rho = {rho} violates Remark 2 (64): rho^2 I must exceed 2 R")
    return np.linalg.inv(M)


def solve_p(K: np.ndarray, Q: np.ndarray, R: np.ndarray, rho: float, nu: float) -> np.ndarray:
    """The P (8x8) that makes (47) an equality: one CARE per subsystem q, from scipy's solver.

    A and B are block diagonal, and so must Q (2x2 blocks) and R (diagonal) be; then P is block
    diagonal too, and solving each block on its own makes its off-diagonal blocks exact zeros.
    A solve of the whole 8x8 equation leaves them at rounding level (some 1e-16), with signs
    that depend on the BLAS kernel the machine picks; through sgn(s) in (45), s = B^T P e of a
    subsystem at rest (e_q = 0) is then +-1 instead of 0, and the closed loop differs from one
    machine to the next (x5 settling in 7.3 s on one, 12.2 s on another, for configs/tuned.yaml).
    """
    from scipy.linalg import solve_continuous_are  # scipy only where P is solved: a run with the
    # printed P, or the plot and summary commands, never import it (some 0.3 s)

    A, B = closed_loop_matrices(K)
    state_weight = Q + nu * np.eye(8)
    input_weight = effective_input_weight(R, rho)
    blocks = np.kron(np.eye(4), np.ones((2, 2))) == 1
    if np.any(state_weight[~blocks]) or np.any(input_weight[~np.eye(4, dtype=bool)]):
        raise ValueError("solve_p: Q must be block diagonal (2x2 blocks) and R diagonal, as (47) "
                         "couples no subsystems")
    P = np.zeros((8, 8))
    for q in range(4):
        rows = slice(2 * q, 2 * q + 2)
        P_q = solve_continuous_are(A[rows, rows], B[rows, q:q + 1], state_weight[rows, rows],
                                   input_weight[q:q + 1, q:q + 1])
        P[rows, rows] = 0.5 * (P_q + P_q.T)
    return P


def riccati_lhs(P, K, Q, R, rho: float, nu: float) -> np.ndarray:
    """The left side of (47) for a given P."""
    A, B = closed_loop_matrices(K)
    middle = 2.0 / rho**2 * np.eye(len(R)) - np.linalg.inv(R)
    return P @ A + A.T @ P + Q + P @ B @ middle @ B.T @ P + nu * np.eye(8)


def block_max_eigenvalues(M: np.ndarray) -> list[float]:
    """Largest eigenvalue of each 2x2 diagonal block (subsystem q) of a symmetric 8x8 matrix."""
    return [float(np.linalg.eigvalsh(M[2 * q: 2 * q + 2, 2 * q: 2 * q + 2]).max()) for q in range(4)]


# A P solved from (47) as an equality leaves its left side at rounding level (~1e-14), either
# sign: that is the equality holding, not the inequality failing.
HOLDS_TOLERANCE = 1e-9


def holds(max_eigenvalue: float) -> bool:
    """Whether (47) holds for a block whose left side has this largest eigenvalue."""
    return max_eigenvalue <= HOLDS_TOLERANCE

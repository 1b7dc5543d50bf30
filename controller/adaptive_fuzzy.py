"""The robust adaptive fuzzy controller of Wu, Karkoub & Wu (2020), Section III.

Per step, with e = x - x_d, s = B^T P e (a 4-vector, one entry per subsystem):

    u   = G_hat^+ (-F_hat + x_d'' - K^T e + u_h + u_s + u_d)                         (41)
    u_h = -1/(2(1 - kappa_g)) R^-1 s                                                 (44)
    u_s = -M_e/(1 - kappa_g) sat(s / phi),  M_e = kappa_f + kappa_g |v0|             (45)
    u_d = -1/(2 nu (1 - kappa_g)) vartheta s                                         (46)
    vartheta' = 1/(2 nu) Gamma s s^T                                                 (48)
    Theta_f'  = gamma_f Xi_f^T s            with the ball projection of (62)         (49)
    Theta_g'  = gamma_g Xi_g^T s u^T        with the box projection of (63)          (50)

where v0 = -F_hat + x_d'' - K^T e, F_hat_q = theta_fq^T xi(x), G_hat_qr = theta_gqr^T xi(x).

Interpretations (the paper leaves these open; see docs/controller.md):
- M_e in (45) bounds terms with the unknown dF, dG; Assumption 4's implementable form is used.
- sat(s/phi) with phi > 0 is a boundary layer; phi = 0 is the paper's pure sgn(s).
- (62) is printed with the condition ||Theta_f||^2 = alpha_f; the smooth projection it comes
  from acts for ||Theta_f||^2 >= alpha_f, which is what is implemented.
- (63) tests the sign of xi^T B^T P e; the sign of the update xi_j s_q u_r also depends on u_r,
  and only testing the whole update keeps Theta_g in its box, so that is what is tested.
- The adaptive laws are integrated by explicit Euler with the loop's measured dt.

The estimates live in one (12, N) array, rows 0-3 Theta_f (theta_f1..4) and rows 4-11 Theta_g
(theta_g11, g12, g21, ..., g42), so F_hat and G_hat come from one matrix-vector product and (49)
and (50) are one rank-1 update. tests/oracle.py holds a per-equation version of the same law.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dger

from controller.fuzzy import FuzzyBasis


@dataclass(frozen=True)
class AdaptiveFuzzyDesign:
    """The designer's parameters of Section III-IV, as arrays."""

    K: np.ndarray  # (4, 2), row q = K_q = [K_q1, K_q2]
    P: np.ndarray  # (8, 8), solution of the Riccati-like inequality (47)
    R: np.ndarray  # (4, 4)
    Gamma: np.ndarray  # (4, 4), rate of (48)
    kappa_f: float
    kappa_g: float
    nu: float
    gamma_f: float  # rate of (49)
    gamma_g: float  # rate of (50)
    boundary_layer: float  # phi of sat(s/phi) in (45); 0 is sgn(s)
    alpha_f: float  # Omega_0f: ||Theta_f||^2 <= alpha_f, (62)
    sigma_f: float  # Omega_f margin, (62)
    G_lower: np.ndarray  # (4, 2), b_jqr, the same for every rule j, (63)
    G_upper: np.ndarray  # (4, 2), c_jqr, (63)
    sigma_g: float  # Omega_g margin, (63)


@dataclass(frozen=True)
class InitialEstimates:
    """Theta_f(0), Theta_g(0), vartheta(0); every rule starts with the same value, as in Section IV."""

    theta_f: np.ndarray  # (4,), each rule's theta_fq(0)
    G_hat: np.ndarray  # (4, 2), each rule's theta_gqr(0), so G_hat(0) is this matrix
    vartheta: np.ndarray  # (4, 4)


class AdaptiveFuzzyController:
    """u = controller.step(x_hat, x_d, xdd_d, dt): eq (41) and one Euler step of (48)-(50)."""

    def __init__(self, basis: FuzzyBasis, design: AdaptiveFuzzyDesign, initial: InitialEstimates):
        self.basis = basis
        self.design = design
        self.initial = initial
        d = design
        one_minus_kg = 1.0 - d.kappa_g
        # s = B^T P e and K^T e from one product: rows 0-3 are rows 2, 4, 6, 8 of P, rows 4-7
        # put K_q1, K_q2 against e_{2q-1}, e_{2q}.
        self._s_and_Ke = np.zeros((8, 8))
        self._s_and_Ke[:4] = d.P[1::2, :]
        for q in range(4):
            self._s_and_Ke[4 + q, 2 * q: 2 * q + 2] = d.K[q]
        self._robust_gain = np.linalg.inv(d.R) / (2.0 * one_minus_kg)  # (44)
        self._vartheta_scale = 1.0 / (2.0 * d.nu * one_minus_kg)  # (46)
        self._switch_scale = 1.0 / one_minus_kg  # (45)
        self._lower = d.G_lower.ravel()
        self._upper = d.G_upper.ravel()
        self._vartheta_rate = d.Gamma / (2.0 * d.nu)  # (48)
        self._rates = np.empty(12)
        self._rates_f = self._rates[:4]
        self._rates_g = self._rates[4:].reshape(4, 2)
        self._estimates = np.empty(12)
        self.F_hat = self._estimates[:4]
        self.G_hat = self._estimates[4:].reshape(4, 2)
        self.reset()

    def reset(self) -> None:
        """Back to the initial estimates (an explicit restart after a fault)."""
        n = self.basis.n_rules
        self._W = np.empty((12, n))
        self._W[:4] = self.initial.theta_f[:, None]
        self._W[4:] = self.initial.G_hat.reshape(8, 1)
        self._W_transposed = self._W.T  # Fortran-ordered view, so BLAS updates W in place
        self._measure_headroom()
        self.vartheta = np.array(self.initial.vartheta, dtype=float)
        # u_h + u_d = -(R^-1 / (2(1 - kappa_g)) + vartheta / (2 nu (1 - kappa_g))) s: one matrix,
        # kept in step with vartheta, so (44) and (46) cost one product per tick.
        self._robust_matrix = self._robust_gain + self._vartheta_scale * self.vartheta
        self._estimates[:4] = self.initial.theta_f
        self._estimates[4:] = self.initial.G_hat.ravel()

    @property
    def theta_f(self) -> np.ndarray:
        """Theta_f as (4, N): row q is theta_fq."""
        return self._W[:4]

    @property
    def theta_g(self) -> np.ndarray:
        """Theta_g as (4, 2, N): [q, r] is theta_gqr."""
        return self._W[4:].reshape(4, 2, -1)

    def norm_theta_f(self) -> float:
        w = self._W[:4].ravel()
        return float(np.sqrt(w @ w))

    def norm_theta_g(self) -> float:
        w = self._W[4:].ravel()
        return float(np.sqrt(w @ w))

    def step(self, x: np.ndarray, x_d: np.ndarray, xdd_d: np.ndarray, dt: float) -> np.ndarray:
        """The control u (2,) for the estimated state x (8,), then adapt over dt seconds."""
        d = self.design
        xi = self.basis(x)
        np.dot(self._W, xi, out=self._estimates)  # F_hat, G_hat: (35)-(36)

        s_and_Ke = self._s_and_Ke @ (x - x_d)
        s = s_and_Ke[:4]
        v0 = xdd_d - self.F_hat - s_and_Ke[4:]
        switch = np.sign(s) if d.boundary_layer == 0.0 else np.clip(s / d.boundary_layer, -1.0, 1.0)
        u_s = -self._switch_scale * (d.kappa_f + d.kappa_g * np.abs(v0)) * switch  # (45)
        u_h_plus_u_d = -(self._robust_matrix @ s)  # (44) + (46)
        u = _left_pseudo_inverse_apply(self.G_hat, v0 + u_h_plus_u_d + u_s)  # (41)

        step = np.multiply.outer(self._vartheta_rate @ s * dt, s)  # (48)
        self.vartheta += step
        self._robust_matrix += self._vartheta_scale * step
        self._adapt(xi, s, u, dt)
        return u

    def _adapt(self, xi: np.ndarray, s: np.ndarray, u: np.ndarray, dt: float) -> None:
        """One Euler step of (49)-(50) with the projections (62)-(63)."""
        d = self.design
        rates = self._rates
        np.multiply(s, d.gamma_f * dt, out=self._rates_f)
        np.multiply.outer(s * (d.gamma_g * dt), u, out=self._rates_g)

        theta_f = self._W[:4].ravel()
        norm_sq = float(theta_f @ theta_f)
        outward = float(s @ self.F_hat)  # Theta_f . (Xi_f^T s): > 0 moves away from the origin
        if norm_sq >= d.alpha_f and outward > 0.0:
            shrink = (norm_sq - d.alpha_f) / (d.sigma_f * norm_sq) * outward
            self._W[:4] *= 1.0 - d.gamma_f * dt * shrink  # (62), the radial part

        # (63) can only act on a row of Theta_g with a rule outside [b, c]. Scanning all N rules
        # of every row each tick is the costliest part of a step, so each row keeps a headroom:
        # its distance to [b, c]'s nearer edge at the last scan, less the most the updates since
        # could have moved any rule (|rate| * max xi per step). Only a spent headroom rescans.
        self._headroom -= np.abs(self._rates_g.ravel()) * xi.max()
        rescan = self._headroom.min() < 0.0
        if rescan:
            self._project_g(xi)
        dger(1.0, xi, rates, a=self._W_transposed, overwrite_a=1)  # W += rates xi^T: (49), (50)
        if rescan:
            self._measure_headroom()

    def _project_g(self, xi: np.ndarray) -> None:
        """(63) for the rows of Theta_g that have rules outside [b, c] and step further out.

        Those rows take their step here, fading to zero at the margin sigma_g, and leave the
        plain rank-1 update to the others.
        """
        d = self.design
        theta_g = self._W[4:]
        rates = self._rates[4:]
        highest, lowest = theta_g.max(axis=1), theta_g.min(axis=1)
        for row in range(8):
            theta, rate = theta_g[row], rates[row]
            if rate > 0.0 and highest[row] > self._upper[row]:
                scale = np.minimum(1.0, 1.0 + (self._upper[row] - theta) / d.sigma_g)
            elif rate < 0.0 and lowest[row] < self._lower[row]:
                scale = np.minimum(1.0, 1.0 + (theta - self._lower[row]) / d.sigma_g)
            else:
                continue
            theta += rate * scale * xi
            rates[row] = 0.0

    def _measure_headroom(self) -> None:
        theta_g = self._W[4:]
        self._headroom = np.minimum(self._upper - theta_g.max(axis=1), theta_g.min(axis=1) - self._lower)


def _left_pseudo_inverse_apply(G: np.ndarray, v: np.ndarray) -> np.ndarray:
    """G^+ v for a 4x2 G of full column rank: (G^T G)^-1 G^T v, in closed form.

    A rank-deficient G_hat gives a non-finite u, which the safety layer turns into a fault;
    the projection (63) is there to keep that from happening.
    """
    (a, b), (_, c) = (G.T @ G).tolist()
    p, q = (v @ G).tolist()
    det = a * c - b * b
    if det <= 1e-12 * a * c or det == 0.0:
        return np.array([np.nan, np.nan])
    return np.array([(c * p - b * q) / det, (a * q - b * p) / det])

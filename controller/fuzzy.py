"""Fuzzy basis functions, eqs (31)-(34).

Rules R_j: IF x1 is C_1j and ... and x8 is C_8j THEN w is E_j, with Gaussian sets, singleton
fuzzifier, product inference and centre-average defuzzification:

    xi_j(x) = prod_i mu_Cij(x_i) / sum_j prod_i mu_Cij(x_i)                          (34)

The paper does not give its sets. This project's rule base is a full grid: each input has its
own list of Gaussian sets and the rules are every combination of them, so N is the product of
the per-input set counts. An input with a single set drops out of xi (its membership cancels in
the normalisation), which is how "a single set" is expressed.

On a grid the normalising sum factorises, sum_j prod_i mu_ij = prod_i sum_k mu_ik, so xi is the
Kronecker product of each input's normalised memberships. That is exact, and it is what makes
N = 1250 rules cheap enough for a 1 kHz loop.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

# Below these, the product of membership totals (or one input's total) is too close to
# underflow for (34) to be computed as a ratio.
_TINY = 1e-200
_TINY_PER_INPUT = 1e-50


@dataclass(frozen=True)
class GaussianSets:
    """The fuzzy sets of one input: mu_k(x) = exp(-((x - centre_k) / width_k)^2)."""

    input_index: int  # 0-based state index (x1 -> 0)
    centres: np.ndarray
    widths: np.ndarray

    def memberships(self, value: float) -> np.ndarray:
        z = (value - self.centres) / self.widths
        return np.exp(-z * z)


class FuzzyBasis:
    """xi(x) of eq (34) for a grid rule base (every combination of the inputs' sets is a rule)."""

    def __init__(self, sets: Sequence[GaussianSets]):
        self.sets = tuple(s for s in sets if len(s.centres) > 1)
        if not self.sets:
            raise ValueError("a fuzzy basis needs at least one input with two or more sets")
        sizes = [len(s.centres) for s in self.sets]
        self.n_rules = int(np.prod(sizes))
        # All inputs' sets side by side, so one pass of numpy evaluates every membership:
        # mu = exp(-(x_i - c)^2 / w^2) = exp((x_i - c)^2 * (-1 / w^2)).
        self._inputs = np.concatenate([np.full(n, s.input_index) for n, s in zip(sizes, self.sets)])
        self._centres = np.concatenate([s.centres for s in self.sets])
        self._neg_inv_w2 = -1.0 / np.concatenate([s.widths for s in self.sets]) ** 2
        self._starts = np.cumsum([0] + sizes[:-1])
        self._mu = np.empty(len(self._centres))
        segments = [self._mu[a: a + n] for a, n in zip(self._starts, sizes)]
        # The Kronecker product is built in place, one input at a time: each stage is a column
        # of the next input's memberships times the row of all products so far, so the inner
        # loop runs along the long row. Rule j's set indices: the first input's varies fastest.
        self._first = segments[0]
        self._stages = []
        products = segments[0]
        for memberships in segments[1:]:
            out = np.empty((len(memberships), len(products)))
            self._stages.append((memberships.reshape(-1, 1), products, out))
            products = out.reshape(-1)
        self._xi = products

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """xi(x), an N-vector of non-negative weights summing to 1.

        Returns a buffer owned by the basis, overwritten on the next call: copy it to keep it.
        """
        mu = self._mu
        np.subtract(x[self._inputs], self._centres, out=mu)
        np.square(mu, out=mu)
        np.multiply(mu, self._neg_inv_w2, out=mu)
        np.exp(mu, out=mu)
        totals = np.add.reduceat(mu, self._starts)
        normaliser = float(totals.prod())  # prod_i sum_k mu_ik, the denominator of (34)
        if normaliser < _TINY:
            normaliser = self._nearest_set_fallback(x, totals)
        self._first *= 1.0 / normaliser
        for memberships, products, out in self._stages:
            np.multiply(memberships, products, out=out)
        return self._xi

    def _nearest_set_fallback(self, x: np.ndarray, totals: np.ndarray) -> float:
        """Far from every set of an input its memberships underflow and (34) nears 0/0.

        Each such input's nearest set takes the whole weight, the limit of (34) as x runs away.
        """
        for start, total, s in zip(self._starts, totals, self.sets):
            if total < _TINY_PER_INPUT:
                memberships = self._mu[start: start + len(s.centres)]
                memberships[:] = 0.0
                memberships[np.argmin(np.abs(x[s.input_index] - s.centres))] = 1.0
        return float(np.add.reduceat(self._mu, self._starts).prod())

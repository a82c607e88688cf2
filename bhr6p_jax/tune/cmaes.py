"""A small (mu/mu_w, lambda) CMA-ES in NumPy: the gradient-free comparison of the tuner.

The standard covariance matrix adaptation evolution strategy (Hansen, "The CMA Evolution
Strategy: A Tutorial", 2016): weighted recombination of the better half, cumulative step-size
adaptation, rank-one and rank-mu covariance updates, with the tutorial's default constants.
It works in the tuner's unconstrained coordinates, so every sample maps into the parameter
bounds.  ``ask()`` gives ``population`` points, ``tell(fitness)`` (lower is better) updates.
Deterministic in its seed.
"""
from __future__ import annotations

import math

import numpy as np


class CMAES:
    def __init__(self, mean, sigma: float, population: int | None = None, seed: int = 0):
        self.mean = np.asarray(mean, np.float64).copy()
        n = self.mean.size
        if n < 1:
            raise ValueError("CMA-ES needs at least one dimension")
        if not sigma > 0.0:
            raise ValueError(f"sigma must be > 0, got {sigma}")
        self.n = n
        self.sigma = float(sigma)
        self.lam = int(population or 4 + math.floor(3 * math.log(n)))
        if self.lam < 2:
            raise ValueError(f"population must be >= 2, got {self.lam}")
        self.mu = self.lam // 2
        w = math.log(self.mu + 0.5) - np.log(np.arange(1, self.mu + 1))
        self.weights = w / w.sum()
        self.mueff = 1.0 / float(np.sum(self.weights ** 2))
        mueff = self.mueff
        self.cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        self.cs = (mueff + 2) / (n + mueff + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + mueff)
        self.cmu = min(1 - self.c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
        self.damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + self.cs
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        self.pc = np.zeros(n)
        self.ps = np.zeros(n)
        self.C = np.eye(n)
        self.generation = 0
        self.rng = np.random.default_rng(seed)
        self._y = None

    def _eig(self):
        C = (self.C + self.C.T) / 2
        d2, B = np.linalg.eigh(C)
        return B, np.sqrt(np.maximum(d2, 1e-20))

    def ask(self) -> np.ndarray:
        """(population, n) candidate points."""
        B, D = self._eig()
        z = self.rng.standard_normal((self.lam, self.n))
        self._y = (z * D) @ B.T
        return self.mean + self.sigma * self._y

    def tell(self, fitness) -> None:
        """Update from the fitness (lower is better) of the points of the last ``ask``."""
        if self._y is None:
            raise RuntimeError("tell() before ask()")
        f = np.asarray(fitness, np.float64)
        if f.shape != (self.lam,):
            raise ValueError(f"expected {self.lam} fitness values, got shape {f.shape}")
        f = np.where(np.isfinite(f), f, np.inf)  # a failed evaluation ranks last
        order = np.argsort(f, kind="stable")[: self.mu]
        y_sel = self._y[order]
        y_w = self.weights @ y_sel
        self.mean = self.mean + self.sigma * y_w
        B, D = self._eig()
        c_inv_sqrt_y = B @ ((B.T @ y_w) / D)
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * c_inv_sqrt_y
        self.generation += 1
        norm_ps = float(np.linalg.norm(self.ps))
        hsig = norm_ps / math.sqrt(1 - (1 - self.cs) ** (2 * self.generation)) / self.chi_n < 1.4 + 2 / (self.n + 1)
        self.pc = (1 - self.cc) * self.pc + (math.sqrt(self.cc * (2 - self.cc) * self.mueff) * y_w if hsig else 0.0)
        rank_mu = (y_sel.T * self.weights) @ y_sel
        self.C = ((1 - self.c1 - self.cmu) * self.C
                  + self.c1 * (np.outer(self.pc, self.pc) + (0.0 if hsig else self.cc * (2 - self.cc)) * self.C)
                  + self.cmu * rank_mu)
        self.sigma *= math.exp((self.cs / self.damps) * (norm_ps / self.chi_n - 1))
        self._y = None

"""The ergodic metric of Prabhakar et al. (2016), Eq. 1, on a rectangular canvas.

Canvas Ω = [0, Lx] × [0, Ly] in metres, origin bottom-left, y up. Coefficient arrays are
indexed ``[kx, ky]`` with 0 ≤ kx, ky < K ("K coefficients" means K per axis).

    F_k(x) = cos(kx π x / Lx) cos(ky π y / Ly) / h_k,   ∫_Ω F_k² = 1
    Λ_k    = (1 + |k|²)^(-3/2)
    ε      = Σ_k Λ_k (c_k − φ_k)²
"""
from __future__ import annotations

import numpy as np

__all__ = ["Basis"]


class Basis:
    """The cosine basis for K coefficients per axis on a canvas of ``size = (Lx, Ly)``."""

    def __init__(self, K: int, size: tuple[float, float]):
        self.K = int(K)
        self.size = (float(size[0]), float(size[1]))
        k = np.arange(self.K)
        Lx, Ly = self.size
        # h_k = sqrt(Lx·Ly·(½ if kx>0)(½ if ky>0)) factors into one term per axis.
        self.hx = np.sqrt(np.where(k > 0, Lx / 2, Lx))
        self.hy = np.sqrt(np.where(k > 0, Ly / 2, Ly))
        self.wx = k * np.pi / Lx  # angular frequency per axis
        self.wy = k * np.pi / Ly
        KX, KY = np.meshgrid(k, k, indexing="ij")
        self.lam = (1.0 + KX**2 + KY**2) ** -1.5
        self.h = np.outer(self.hx, self.hy)

    # -- values at points -------------------------------------------------------------
    def factors(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis factors (N, K) so that F_k(x_n) = fx[n, kx] · fy[n, ky]."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        fx = np.cos(np.outer(xy[:, 0], self.wx)) / self.hx
        fy = np.cos(np.outer(xy[:, 1], self.wy)) / self.hy
        return fx, fy

    def F(self, xy: np.ndarray) -> np.ndarray:
        """F_k at points, shape (N, K, K)."""
        fx, fy = self.factors(xy)
        return fx[:, :, None] * fy[:, None, :]

    def grad_F(self, p: np.ndarray) -> np.ndarray:
        """∇F_k at one point p, shape (2, K, K)."""
        x, y = float(p[0]), float(p[1])
        cx, sx = np.cos(self.wx * x) / self.hx, -self.wx * np.sin(self.wx * x) / self.hx
        cy, sy = np.cos(self.wy * y) / self.hy, -self.wy * np.sin(self.wy * y) / self.hy
        return np.stack([np.outer(sx, cy), np.outer(cx, sy)])

    # -- coefficients -----------------------------------------------------------------
    def grid_tables(self, width_px: int, height_px: int) -> tuple[np.ndarray, np.ndarray]:
        """Cosine tables (K, W) and (K, H) at pixel centres; image row 0 is the top edge."""
        Lx, Ly = self.size
        xs = (np.arange(width_px) + 0.5) / width_px * Lx
        ys = Ly - (np.arange(height_px) + 0.5) / height_px * Ly
        Cx = np.cos(np.outer(self.wx, xs)) / self.hx[:, None]
        Cy = np.cos(np.outer(self.wy, ys)) / self.hy[:, None]
        return Cx, Cy

    def phi_k(self, density: np.ndarray, tables=None) -> np.ndarray:
        """φ_k = ∫ φ F_k of a non-negative pixel grid (row 0 at the top), normalised to ∫φ = 1."""
        d = np.asarray(density, dtype=float)
        H, W = d.shape
        total = d.sum()
        if not np.isfinite(total) or total <= 0:
            raise ValueError("the density is empty: it has no mass to normalise")
        Cx, Cy = tables if tables is not None else self.grid_tables(W, H)
        # ∫ φ F_k with φ = d / (Σd·dA): the pixel area cancels.
        return (Cx @ (d.T / total)) @ Cy.T

    def c_k(self, xy: np.ndarray) -> np.ndarray:
        """Time average of F_k along a path sampled uniformly in time."""
        fx, fy = self.factors(xy)
        return fx.T @ fy / len(fx)

    def metric(self, ck: np.ndarray, phik: np.ndarray) -> float:
        """ε = Σ Λ_k (c_k − φ_k)²."""
        return float(np.sum(self.lam * (ck - phik) ** 2))

    def running_metric(self, xy: np.ndarray, phik: np.ndarray, at: np.ndarray) -> np.ndarray:
        """ε of the path's first i+1 samples for each sample index i in ``at`` (ascending).

        Sums F_k block by block between the requested indices with one matrix product per
        block, so a long path costs N·K² multiply-adds and no N×K² array.
        """
        fx, fy = self.factors(xy)
        at = np.asarray(at, dtype=int)
        out = np.empty(len(at))
        acc = np.zeros((self.K, self.K))
        start = 0
        for j, i in enumerate(at):
            acc += fx[start : i + 1].T @ fy[start : i + 1]
            start = i + 1
            out[j] = self.metric(acc / (i + 1), phik)
        return out

    def reconstruct(self, ck: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
        """φ̂(x) = Σ c_k F_k(x) on a pixel grid (row 0 at the top)."""
        Cx, Cy = self.grid_tables(width_px, height_px)
        return Cy.T @ ck.T @ Cx

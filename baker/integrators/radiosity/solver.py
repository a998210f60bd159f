"""The radiosity solvers: t = d + F (rho * t) by Jacobi, Gauss-Seidel or progressive
refinement (see the package docstring), and the residual norm they stop on."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...color import LUMA
from ...errors import SettingsError
from ...settings import MAX_BOUNCES
from .settings import SOLVERS

MAX_SWEEPS = 1000


def _norm(x: np.ndarray, area: np.ndarray) -> float:
    return float(area @ np.abs(x @ LUMA))


def _series_rest(res: list[float]) -> float:
    """Jacobi's bounces left out, relative to the solution: res[-1] is the last bounce's relative
    size, and the bounces after it shrink about geometrically by r = res[-1] / res[-2] (the
    scene's effective albedo x form factor), so they add up to res[-1] / (1 - r). Stopping on
    that, not on res[-1] alone, keeps bright closed rooms (r ~ 0.9: a tail 10x the last bounce)
    within ``tolerance`` of the infinite-bounce answer."""
    if len(res) < 2 or res[-2] <= 0:
        return res[-1] if res else 0.0
    r = min(res[-1] / res[-2], 0.999)
    return res[-1] / (1.0 - max(r, 0.0))


def solve(F, rho: np.ndarray, d: np.ndarray, area: np.ndarray, *, solver: str = "jacobi",
          bounces: int = MAX_BOUNCES, tolerance: float = 1e-4) -> tuple[np.ndarray, list[float]]:
    """Solve t = d + F (rho * t).

    F: (P,P) sparse; rho, d: (P,3); area: (P,) weights of the residual norm.
    Returns (t (P,3) float64, residuals): residuals[k] is the relative residual of the iterate
    after iteration k (Jacobi: the relative size of bounce k+1, which iteration k+1 would add).
    """
    d = np.asarray(d, np.float64)
    rho = np.asarray(rho, np.float64)
    area = np.asarray(area, np.float64)
    F = sp.csr_matrix(F, dtype=np.float64) if F.dtype != np.float64 else sp.csr_matrix(F)
    res: list[float] = []
    if bounces <= 0 or F.nnz == 0 or not d.any():
        return d.copy(), res
    scale = lambda t: max(_norm(t, area), 1e-300)  # noqa: E731
    if solver == "jacobi":
        t = d.copy()
        step = F @ (rho * d)  # bounce 1
        for _ in range(int(bounces)):
            t += step
            step = F @ (rho * step)  # the next bounce = the residual d + F(rho t) - t of t
            res.append(_norm(step, area) / scale(t))
            if _series_rest(res) < tolerance:
                break
        return t, res
    if solver == "gauss-seidel":
        from scipy.sparse.linalg import spsolve_triangular

        low = sp.tril(F, 0, format="csr")
        up = sp.triu(F, 1, format="csr")
        eye = sp.identity(F.shape[0], format="csr")
        t = d.copy()
        lowers = [(eye - low @ sp.diags(rho[:, c])).tocsr() for c in range(3)]
        for _ in range(MAX_SWEEPS):
            rhs = d + up @ (rho * t)
            t = np.column_stack([spsolve_triangular(lowers[c], rhs[:, c], lower=True)
                                 for c in range(3)])
            r = d + F @ (rho * t) - t
            res.append(_norm(r, area) / scale(t))
            if res[-1] < tolerance:
                break
        return t, res
    if solver == "progressive":
        Fc = F.tocsc()
        t = d.copy()
        unshot = rho * d
        for _ in range(MAX_SWEEPS * 10):
            power = area * np.abs(unshot @ LUMA)
            total = power.sum()
            if total <= 0:
                res.append(0.0)
                break
            order = np.argsort(-power, kind="stable")
            k = int(np.searchsorted(np.cumsum(power[order]), 0.5 * total)) + 1
            shoot = np.sort(order[:k])
            got = Fc[:, shoot] @ unshot[shoot]
            t += got
            unshot[shoot] = 0.0
            unshot += rho * got
            res.append(_norm(F @ unshot, area) / scale(t))  # residual d + F(rho t) - t = F unshot
            if res[-1] < tolerance:
                break
        return t, res
    raise SettingsError(f"unknown radiosity solver {solver!r}", subject="solver",
                        fix=f"use one of {', '.join(SOLVERS)}", code="E-SETTINGS")


EMITTERS_PER_PASS = 8  # right-hand sides per sparse product in `solve_each` (memory: 3 x 3 x 8
# dense (P,) float64 columns at once)


def solve_each(F, rho: np.ndarray, d: np.ndarray, area: np.ndarray, *, solver: str = "jacobi",
               bounces: int = MAX_BOUNCES, tolerance: float = 1e-4,
               at_least: int = 0) -> tuple[np.ndarray, list[int]]:
    """`solve` for each of E right-hand sides d (E,P,3) apart: (t (E,P,3) float64, iterations
    each got).

    Jacobi solves them side by side (one sparse product per iteration for up to
    EMITTERS_PER_PASS of them: F is read once for all) and runs ``at_least`` iterations (the
    combined solve's count: then sum_e t_e is the combined solve's t, up to rounding, since
    k Jacobi iterations are linear in d), and on until every one of them has its own bounces
    left below ``tolerance`` (or ``bounces`` are done): any non-negative mix of them is then
    within ``tolerance`` too. The other solvers solve each to ``tolerance`` with `solve`."""
    d = np.asarray(d, np.float64)
    E, P = d.shape[0], d.shape[1]
    if solver != "jacobi":
        out, its = np.empty_like(d), []
        for e in range(E):
            out[e], res = solve(F, rho, d[e], area, solver=solver, bounces=bounces, tolerance=tolerance)
            its.append(len(res))
        return out, its
    rho = np.asarray(rho, np.float64)
    area = np.asarray(area, np.float64)
    out = d.copy()
    its = [0] * E
    if bounces <= 0 or F.nnz == 0 or E == 0:
        return out, its
    F = sp.csr_matrix(F, dtype=np.float64) if F.dtype != np.float64 else sp.csr_matrix(F)
    for lo in range(0, E, EMITTERS_PER_PASS):
        hi = min(lo + EMITTERS_PER_PASS, E)
        k = hi - lo
        rho_k = np.tile(rho, (1, k))
        t = d[lo:hi].transpose(1, 0, 2).reshape(P, 3 * k)  # (P, 3k): emitter-major columns
        step = F @ (rho_k * t)
        res: list[list[float]] = [[] for _ in range(k)]
        done = np.array([not d[e].any() for e in range(lo, hi)])  # nothing to solve
        n = 0
        for it in range(int(bounces)):
            n = it + 1
            t += step
            step = F @ (rho_k * step)
            for j in range(k):
                if not done[j]:
                    sl = slice(3 * j, 3 * j + 3)
                    res[j].append(_norm(step[:, sl], area) / max(_norm(t[:, sl], area), 1e-300))
                    done[j] = n >= at_least and _series_rest(res[j]) < tolerance
            if done.all() and n >= at_least:
                break
        out[lo:hi] = t.reshape(P, k, 3).transpose(1, 0, 2)
        its[lo:hi] = [n] * k
    return out, its

"""Numpy references the kernels are tested against."""
import numpy as np


def brute_force_intersect(orig, dirs, tris, tmax=np.inf, chunk=256, tmin=0.0):
    """Closest hit of each ray against every triangle in float64 (Moeller-Trumbore).

    Returns (t, prim, t_second): t_second is the next-closest distinct hit distance, so tests
    can tell ambiguous rays (two hits within rounding of each other) from real mismatches.
    """
    o = np.asarray(orig, np.float64)
    d = np.asarray(dirs, np.float64)
    v0, v1, v2 = (np.asarray(tris[:, k], np.float64) for k in range(3))
    e1, e2 = v1 - v0, v2 - v0
    n = len(o)
    best_t = np.full(n, np.inf)
    best_p = np.full(n, -1, np.int64)
    second = np.full(n, np.inf)
    for a in range(0, n, chunk):
        oo, dd = o[a:a + chunk, None, :], d[a:a + chunk, None, :]
        p = np.cross(dd, e2[None])
        det = np.einsum("rfk,fk->rf", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = oo - v0[None]
            u = np.einsum("rfk,rfk->rf", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("rfk,rfk->rf", dd, q) * inv
            t = np.einsum("rfk,fk->rf", q, e2) * inv
        ok = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > tmin) & (t < tmax)
        t = np.where(ok, t, np.inf)
        idx = np.argsort(t, axis=1)[:, :2]
        rows = np.arange(len(t))
        best_t[a:a + chunk] = t[rows, idx[:, 0]]
        best_p[a:a + chunk] = np.where(np.isfinite(t[rows, idx[:, 0]]), idx[:, 0], -1)
        second[a:a + chunk] = t[rows, idx[:, 1]] if t.shape[1] > 1 else np.inf
    return best_t, best_p, second


def furnace_radiance(le: float, rho: float, depth: int) -> float:
    """Radiance seen inside a closed box whose walls emit le and reflect rho, after at most
    ``depth`` scattering events: le * (1 - rho^(depth+1)) / (1 - rho)."""
    if rho == 1.0:
        return le * (depth + 1)
    return le * (1 - rho ** (depth + 1)) / (1 - rho)

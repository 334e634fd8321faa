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


def count_sort_reference(keys, num_buckets, empty=0xFFFFFFFF):
    """(perm, start, count) of a stable counting sort, from np.argsort and np.bincount."""
    keys = np.asarray(keys, np.uint32)
    idx = np.nonzero(keys != empty)[0]
    perm = idx[np.argsort(keys[idx], kind="stable")]
    count = np.bincount(keys[idx], minlength=num_buckets).astype(np.uint32)
    start = (np.cumsum(count) - count).astype(np.uint32)
    return perm.astype(np.uint32), start, count


def _hash64(x):
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def grid_bucket_reference(pos, inv_w, num_buckets, box=None):
    """Numpy twin of assign_buckets in cl/hashgrid.cl (finite p): hash64 of the cell's id in
    ``box`` (clcache.cache.grid_box), or of its packed coordinates without one, mod T."""
    if box is not None:
        key = cell_id_reference(pos, inv_w, box).astype(np.uint64)
    else:
        g = np.floor(np.asarray(pos, np.float32)[:, :3] * np.float32(inv_w))
        c = np.clip(g, -9.2e18, 9.2e18).astype(np.int64).view(np.uint64)
        m = np.uint64(0x1FFFFF)
        key = (c[:, 0] & m) | ((c[:, 1] & m) << np.uint64(21)) | ((c[:, 2] & m) << np.uint64(42))
    with np.errstate(over="ignore"):
        h = _hash64(key)
    return (h % np.uint64(num_buckets)).astype(np.uint32)


def cell_id_reference(pos, inv_w, box):
    """Numpy twin of grid_cell_id(grid_cell(p * inv_w), lo, dims) in cl/hashgrid.h: the cell's
    index in the box ``(lo, dims)`` of clcache.cache.grid_box, wrapped to 32 bits outside it."""
    lo, dims = (np.asarray(a, np.int64) for a in box)
    r = np.floor(np.asarray(pos, np.float32)[:, :3] * np.float32(inv_w)).astype(np.int64) - lo[:3]
    return ((r[:, 0] + dims[0] * r[:, 1] + dims[3] * r[:, 2]) & 0xFFFFFFFF).astype(np.uint32)


def oct_decode_reference(v: np.ndarray) -> np.ndarray:
    """Numpy twin of ``oct_decode`` in ``cl/hashgrid.h`` (unit vectors)."""
    e = np.stack([(v & 0xFFFF).astype(np.float32), (v >> 16).astype(np.float32)], 1)
    e = e * np.float32(2.0 / 65535.0) - 1
    n = np.concatenate([e, (1 - np.abs(e).sum(1))[:, None]], 1)
    t = np.maximum(-n[:, 2], 0)[:, None]
    n[:, :2] += np.where(n[:, :2] >= 0, -t, t)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def cache_radiance_reference(x, n, rho, pos, nrm, flux, voxel, h, plane, gather, normal_cos=0.9):
    """Numpy twin of cache_radiance in cl/cache.h (flux already divided by N)."""
    inv_w = np.float32(1.0 / voxel)
    lim = np.float32(9.2e18)  # cells saturate, as floor_sat does
    cells = np.clip(np.floor(pos.astype(np.float32) * inv_w), -lim, lim).astype(np.int64)
    out = np.zeros((len(x), 3))
    for q in range(len(x)):
        g = np.float32(x[q]).astype(np.float32) * inv_w
        c0 = np.clip(np.floor(g), -lim, lim).astype(np.int64)
        if gather == "voxel":
            ok = (cells == c0).all(axis=1)
        else:
            lo = c0 - (g - np.floor(g) < 0.5)
            ok = ((cells >= lo) & (cells <= lo + 1)).all(axis=1)
        d = pos - x[q]
        ok &= np.abs(d @ n[q]) <= plane
        ok &= nrm @ n[q] >= normal_cos
        r2 = (d.astype(np.float64) ** 2).sum(1) / h ** 2
        ok &= r2 < 1
        k = (1 - r2[ok]) ** 2
        out[q] = rho[q] * (k[:, None] * flux[ok]).sum(0) * 3 / (np.pi ** 2 * h ** 2)
    return out


def truncated_kernel_mass(samples=400):
    """Mean over points x of a voxel's square face of the Silverman kernel mass (h = sqrt(2) w)
    that lies inside that face: the factor by which the seed's voxel-only gather under-
    estimates a uniform irradiance on an axis-aligned plane. Midpoint rule, both integrals."""
    u = (np.arange(samples) + 0.5) / samples
    xs = np.stack(np.meshgrid(u[::8], u[::8]), -1).reshape(-1, 2)
    ys = np.stack(np.meshgrid(u[::4], u[::4]), -1).reshape(-1, 2)
    r2 = ((xs[:, None] - ys[None]) ** 2).sum(-1) / 2.0
    k = 3 / np.pi * np.maximum(0, 1 - r2) ** 2 / 2.0
    return float(k.mean(axis=1).mean())

/* hashgrid.h - the spatial hash grid of the ambient light cache (host: clcache/cache/grid.py
 * numbers the cells and reads the rows back, clcache/cache/sort.py sorts photons into it).
 *
 * A point p lies in cell floor(p / w) (64-bit, saturating, so no voxel width or coordinate can
 * overflow it); the cell's bucket is hash64 (the project's one hash function) of its key, mod
 * T. The key is the cell's id where the host numbered the scene's cells (CACHE_CELL_IDS,
 * below), else its three coordinates packed 21 bits each. Buckets are shared by colliding
 * cells (and cells 2^21 voxels apart on an axis share a packed key), so a lookup keeps only
 * photons whose own cell equals the query's: exact, by the photon's stored cell id where the
 * cells are numbered, else by its cell recomputed from the stored position.
 *
 * A traced photon's slot (32 bytes): pos = (xyz, as_float(oct-encoded normal)), flux =
 * (rgb, 0); the normal is the surface's geometric normal turned to the side the photon
 * arrived from. The sorted cache is CACHE_FLOATS x `stride` floats (44 bytes a photon), in
 * bucket order and padded by 4 photons so a lookup loads four photons from any bucket's
 * start, m included (an empty bucket after the last photon; cache.h): first each photon's
 * flux as a float4 (r, g, b, 0; the padding's zero), then seven rows of `stride` floats:
 * x, y, z (the padding's NaN), unit normal x, y, z, and the cell id (uint bits).
 *
 * Cell ids: where the scene's box of cells, widened by CELL_MARGIN, has under 2^32 cells and
 * every coordinate is under 2^22 voxels from the origin, the host passes its first cell `lo`
 * and its size `dims` (x, y, z, x * y), and a cell's id is its index in the box: one integer
 * compare a photon in the lookup instead of three floors. Equal ids mean equal cells for any
 * two cells at most 2 apart on each axis, inside the box or not: for such cells, a wrapped
 * id difference dx + X dy + XY dz is 0 mod 2^32 only if it is 0 (its size is below 2^32),
 * and with every size >= 5 (the margin) that needs dx = dy = dz = 0. Every photon of positive
 * weight is that close to the query: h = sqrt(2) w spans at most 2 cells, or 1 (h = w / 2)
 * past the neighbours' block, and below 2^22 voxels float rounding adds less than half a
 * cell. So no range test is needed, even for a query off the scene. */
#ifndef CLCACHE_HASHGRID_H
#define CLCACHE_HASHGRID_H
#include "core/hash.h"
#include "core/math.h"
#include "core/layouts.h" /* GRID_EMPTY, CACHE_FLOATS, CacheGrid (clcache/core/layouts.py) */

/* floor(x) as a 64-bit integer, saturated (no float-to-integer overflow for any x; NaN gives
 * the low end). Nested selects rather than mn(mx()): PoCL vectorises kernels calling this
 * across work-items only so (assign_buckets, with scalar loads; docs/PERF.md: Photon cache:
 * sort). */
ALWAYS_INLINE long floor_sat(float x)
{
    float f = FLOOR(x);
    return (long)(f > -9.2e18f ? (f < 9.2e18f ? f : 9.2e18f) : -9.2e18f);
}

/* floor_sat of four values before the conversion: the float a cell's coordinate equals. */
ALWAYS_INLINE float4 grid_floor4(float4 g)
{
    return mn4(mx4(FLOOR4(g), (float4)(-9.2e18f)), (float4)(9.2e18f));
}

/* The cell of a point at g = p / w. */
ALWAYS_INLINE long3 grid_cell(float3 g)
{
    return (long3)(floor_sat(g.x), floor_sat(g.y), floor_sat(g.z));
}

/* Index of cell (x, y, z) in the box of `dims` cells from `lo`, wrapped to 32 bits outside
 * it (the header says why that is still exact). Scalar arguments, as below, so kernels over
 * many photons (assign_buckets, photon_rows) stay vectorisable across work-items. */
ALWAYS_INLINE uint grid_cell_id(long x, long y, long z, int4 lo, uint4 dims)
{
    return (uint)(x - lo.x) + dims.x * (uint)(y - lo.y) + dims.w * (uint)(z - lo.z);
}

/* The hash key of a cell where the cells are not numbered: its coordinates packed 21 bits
 * each (cells 2^21 voxels apart on an axis share it). */
ALWAYS_INLINE ulong grid_pack(long x, long y, long z)
{
    const ulong m = 0x1FFFFFUL;
    return ((ulong)x & m) | (((ulong)y & m) << 21) | (((ulong)z & m) << 42);
}

/* Hash key of cell (x, y, z): its id in the box where one is passed (dims.x > 0), else
 * grid_pack. The id is also the cheaper key: the lookup computes it anyway, and a packed
 * key costs seven more integer operations a lookup. Both are formed and one masked out:
 * with a select, PoCL no longer vectorised assign_buckets (docs/PERF.md: Photon cache:
 * sort). */
ALWAYS_INLINE ulong grid_key(long x, long y, long z, int4 lo, uint4 dims)
{
    ulong id = grid_cell_id(x, y, z, lo, dims);
    ulong packed = grid_pack(x, y, z);
    ulong use_id = -(ulong)(dims.x != 0);
    return (id & use_id) | (packed & ~use_id);
}

/* Bucket of a cell's key: one hash64 (a third of hash3's work, which lookups feel:
 * docs/PERF.md: Photon cache: lookup), mod T; a power-of-two T (the default) masks instead,
 * the same bucket without a 64-bit division, decided at build time where the host knows T
 * (CACHE_BUCKETS_POW2: the lookup kernels) and per call elsewhere (the sort). */
ALWAYS_INLINE uint grid_bucket(ulong key, uint num_buckets)
{
    ulong h = hash64(key);
    ulong t = num_buckets;
#if CACHE_BUCKETS_POW2
    return (uint)(h & (t - 1));
#else
    return (uint)((t & (t - 1)) == 0 ? h & (t - 1) : h % t);
#endif
}

/* Octahedral unit-vector encoding, 16 bits per coordinate (error < 1e-4 rad). */
ALWAYS_INLINE uint oct_encode(float3 n)
{
    float s = absf(n.x) + absf(n.y) + absf(n.z);
    float2 e = n.xy / (s > 0.0f ? s : 1.0f);
    if (n.z < 0.0f)
        e = (float2)((1.0f - absf(e.y)) * (e.x < 0.0f ? -1.0f : 1.0f),
                     (1.0f - absf(e.x)) * (e.y < 0.0f ? -1.0f : 1.0f));
    float2 u = (e * 0.5f + 0.5f) * 65535.0f + 0.5f; /* round to nearest, within [0, 65535] */
    return (uint)mn(mx(u.x, 0.0f), 65535.0f) | ((uint)mn(mx(u.y, 0.0f), 65535.0f) << 16);
}

/* A code's direction before normalising (its 1-norm is 1, so it is never zero). Scalars, no
 * float3: photon_rows (hashgrid.cl) stays vectorisable across work-items. */
ALWAYS_INLINE void oct_decode(uint code, float *x, float *y, float *z)
{
    float ex = (float)(code & 0xFFFFu) * (2.0f / 65535.0f) - 1.0f;
    float ey = (float)(code >> 16) * (2.0f / 65535.0f) - 1.0f;
    *z = 1.0f - absf(ex) - absf(ey);
    float t = mx(-*z, 0.0f);
    *x = ex + (ex >= 0.0f ? -t : t);
    *y = ey + (ey >= 0.0f ? -t : t);
}

#endif

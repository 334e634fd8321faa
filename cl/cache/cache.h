/* cache.h - the ambient light cache lookup, shared by the renderer (wavefront.cl) and the
 * test/benchmark kernel lookup_points (hashgrid.cl). Host: clcache/cache/photon_cache.py,
 * which forms the CacheGrid scalars and passes the cache's kernel arguments.
 *
 * Outgoing radiance at a diffuse point x with reflectance rho (see
 * clcache/cache/photon_cache.py for the derivation):
 *   L(x) = rho/pi * 1/(N h^2) * sum_i k(|x - p_i| / h) Phi_i,
 * with the Silverman kernel k(t) = 3/pi (1 - t^2)^2 for t < 1, N photon paths emitted and
 * Phi_i the flux a photon carried onto its surface. The sum runs over photons of the query's
 * voxel (CACHE_GATHER_NEIGHBOURS: of the 2x2x2 voxels nearest x) that lie on x's plane.
 * All constant factors are one multiplication after the sum, by a product the host forms
 * in float64 (so tiny voxels' 1/h^2 cannot overflow float32 on its own): params = (1/w,
 * 1/h^2, 3/(pi^2 N h^2), max distance from the plane). */
#ifndef CLCACHE_CACHE_H
#define CLCACHE_CACHE_H
#include "cache/hashgrid.h"

#define CACHE_NORMAL_COS 0.9f  /* photon and query normals within ~26 degrees */

#if CACHE_CELL_IDS
#define CELL_MATCH4(j) (as_uint4(LOAD4(r + 6 * st + (j))) == id)
#else
#if CACHE_CELLS_SATURATE
#define CELL_FLOOR4(g) grid_floor4(g)
#else
#define CELL_FLOOR4(g) FLOOR4(g)
#endif
#define CELL_MATCH4(j) ((CELL_FLOOR4(px * iw) == cf.x) & (CELL_FLOOR4(py * iw) == cf.y) & \
                        (CELL_FLOOR4(pz * iw) == cf.z))
#endif

typedef struct {
    __global const uint *start;
    __global const uint *count;
    __global const float *rows; /* the cache's photons, laid out as hashgrid.h says */
    CacheGrid g;                /* its scalars (clcache/core/layouts.py) */
} Cache;

/* A cell as the lookup names it: its id where the host numbered the cells (CACHE_CELL_IDS),
 * else its coordinates. */
#if CACHE_CELL_IDS
typedef uint CellKey;
#else
typedef long3 CellKey;
#endif

/* A cell's bucket: hash64 of its id, or of its packed coordinates (hashgrid.h). */
ALWAYS_INLINE uint cache_bucket(const Cache *c, CellKey cell)
{
#if CACHE_CELL_IDS
    return grid_bucket(cell, c->g.buckets);
#else
    return grid_bucket(grid_pack(cell.x, cell.y, cell.z), c->g.buckets);
#endif
}

/* Sum over the photons of one cell's bucket, four photons per step: one float4 load per
 * geometry row gives four photons' x (y, z, normal x, ...), so no transposes and no decode.
 * Distance from the plane (|dn| by clearing the sign bit), the normal (unit, stored) and the
 * photon's own cell (another cell may share the bucket) are tested branch-free and
 * uncounted weights selected to zero, never multiplied; the kernel's support is its
 * max(1 - r^2, 0), which is 0 for a NaN r^2 too. Lanes past the bucket's end need no mask of
 * their own: they hold the next buckets' photons, whose cells hash elsewhere and so fail the
 * cell test, or the padding, whose NaN positions get no weight (the rows are padded for the
 * load). Each photon's flux is one float4 added with its weight (four chained FMAs a step,
 * no horizontal sums). The cell test compares stored cell ids where the host numbered the
 * cells (CACHE_CELL_IDS: one integer compare, not three floors; docs/PERF.md: Photon cache:
 * lookup); elsewhere it compares float floors,
 * exactly grid_cell's 64-bit test, since a stored position's cell is a float's floor, which
 * cell's float must equal, clamped as floor_sat clamps only where the host found that the
 * scene's cells may saturate (CACHE_CELLS_SATURATE, clcache/cache/photon_cache.py). */
ALWAYS_INLINE float3 cache_gather_cell(const Cache *c, CellKey cell, float3 x, float3 n)
{
#if CACHE_CELL_IDS
    uint id = cell;
#else
    float3 cf = (float3)((float)cell.x, (float)cell.y, (float)cell.z);
#if CACHE_GATHER_NEIGHBOURS
    /* a neighbour no float names (beside a cell beyond 2^24 voxels) holds no photon, and its
     * rounded float would name another cell */
    if ((long)cf.x != cell.x || (long)cf.y != cell.y || (long)cf.z != cell.z)
        return (float3)(0.0f);
#endif
#endif
    uint b = cache_bucket(c, cell);
    uint s = c->start[b], e = s + c->count[b];
    const float iw = c->g.params.x, ih2 = c->g.params.y, dmax = c->g.params.w;
    const uint st = c->g.stride;
    __global const float4 *flux = (__global const float4 *)c->rows;
    __global const float *r = c->rows + 4 * st;
    float4 sum = (float4)(0.0f);
    uint j = s;
    do { /* one step even for an empty bucket, so no branch to mispredict where a bucket
          * holds 0-4 photons, as most do (docs/PERF.md: Photon cache: lookup); the rows are
          * padded for it */
        float4 px = LOAD4(r + j), py = LOAD4(r + st + j), pz = LOAD4(r + 2 * st + j);
        float4 dx = px - x.x, dy = py - x.y, dz = pz - x.z;
        float4 r2 = (dx * dx + dy * dy + dz * dz) * ih2;
        float4 dn = dx * n.x + dy * n.y + dz * n.z;
        float4 mdn = LOAD4(r + 3 * st + j) * n.x + LOAD4(r + 4 * st + j) * n.y +
                     LOAD4(r + 5 * st + j) * n.z;
        int4 ok = (as_float4(as_uint4(dn) & 0x7FFFFFFFu) <= dmax) &
                  (mdn >= CACHE_NORMAL_COS) & CELL_MATCH4(j);
        float4 k = mx4(1.0f - r2, (float4)(0.0f));
        float4 wk = ok ? k * k : (float4)(0.0f);
        __global const float4 *fj = flux + j;
        sum = FMA4((float4)(wk.w), fj[3], FMA4((float4)(wk.z), fj[2],
                   FMA4((float4)(wk.y), fj[1], FMA4((float4)(wk.x), fj[0], sum))));
        j += 4;
    } while (j < e);
    return sum.xyz;
}

#if CACHE_CELL_IDS
/* The first of the cells a query at g = x / w gathers from (below), as grid_cell_id names
 * it. Where the cells are numbered, every scene coordinate lies under 2^22 voxels from the
 * origin (grid_box in clcache/cache/grid.py), so a query on the scene converts its floors as
 * one int4 (two vector operations for six; and its neighbours' ids are sums). A point past
 * 2^31 voxels gets whatever id its device's conversion gives, which is harmless: any photon
 * that id names lies far from it, outside the kernel's support. */
ALWAYS_INLINE CellKey query_cells(const Cache *c, float3 g)
{
    float4 g4 = (float4)(g, 0.0f), f = FLOOR4(g4);
    int4 lo = convert_int4(f);
#if CACHE_GATHER_NEIGHBOURS
    lo += g4 - f < 0.5f; /* a true vector compare is -1 */
#endif
    int4 d = lo - c->g.grid_lo;
    return (uint)d.x + c->g.grid_dims.x * (uint)d.y + c->g.grid_dims.w * (uint)d.z;
}

/* The cell k steps (x, y, z = bits 0, 1, 2 of k) above lo: ids wrap as grid_cell_id's. */
ALWAYS_INLINE CellKey query_cell_k(const Cache *c, CellKey lo, int k)
{
    return lo + (uint)(k & 1) + c->g.grid_dims.x * (uint)((k >> 1) & 1) +
           c->g.grid_dims.w * (uint)(k >> 2);
}
#else
/* The first of the cells a query at g = x / w gathers from: its own, or with
 * CACHE_GATHER_NEIGHBOURS the low corner of the 2x2x2 block nearest it (below). Its cell is
 * grid_cell's, with the saturation only where the host found that the scene's cells may
 * need it (elsewhere |g| < 2^60: the conversion cannot overflow, and the saturation's
 * selects are saved; docs/PERF.md: Photon cache: lookup). */
ALWAYS_INLINE CellKey query_cells(const Cache *c, float3 g)
{
#if CACHE_CELLS_SATURATE
    long3 lo = grid_cell(g);
#else
    long3 lo = (long3)((long)FLOOR(g.x), (long)FLOOR(g.y), (long)FLOOR(g.z));
#endif
#if CACHE_GATHER_NEIGHBOURS
    lo.x -= g.x - FLOOR(g.x) < 0.5f;
    lo.y -= g.y - FLOOR(g.y) < 0.5f;
    lo.z -= g.z - FLOOR(g.z) < 0.5f;
#endif
    return lo;
}

ALWAYS_INLINE CellKey query_cell_k(const Cache *c, CellKey lo, int k)
{
    return lo + (long3)(k & 1, (k >> 1) & 1, k >> 2);
}
#endif

/* A query gathers from its own voxel, or with CACHE_GATHER_NEIGHBOURS from the 2x2x2 block
 * nearest it, which covers every point within w/2 of it, so with h = w/2 no photon of
 * positive weight is missed: no seams at voxel faces. */
#if CACHE_GATHER_NEIGHBOURS
#define QUERY_CELLS 8
#else
#define QUERY_CELLS 1
#endif

/* Cached outgoing radiance at x (unit normal n on the viewer's side, reflectance rho). */
ALWAYS_INLINE float3 cache_radiance(const Cache *c, float3 x, float3 n, float3 rho)
{
    CellKey lo = query_cells(c, x * c->g.params.x);
    float3 sum = (float3)(0.0f);
    for (int k = 0; k < QUERY_CELLS; ++k)
        sum += cache_gather_cell(c, query_cell_k(c, lo, k), x, n);
    return rho * (sum * c->g.params.z);
}

/* Starts a lookup at x early: its bucket's entry prefetched as soon as a vertex knows its
 * point, so that it arrives while the vertex loads its material, which decides whether it
 * reads the cache. The bucket is the one cache_radiance computes again; the compiler merges
 * the two (one hash in the build). Not for CACHE_GATHER_NEIGHBOURS: its eight buckets'
 * prefetches cost more than they saved (docs/PERF.md: Photon cache: lookup). */
ALWAYS_INLINE void cache_prefetch(const Cache *c, float3 x)
{
#if !CACHE_GATHER_NEIGHBOURS
    uint b = cache_bucket(c, query_cells(c, x * c->g.params.x));
    PREFETCH(c->start + b);
    PREFETCH(c->count + b);
#endif
}

#endif

/* hashgrid.cl - stable counting sort of photons into hash-grid buckets, and cache lookups
 * for tests and benchmarks (host: clcache/cache/sort.py, which derives the structure, and
 * clcache/cache/photon_cache.py's lookup).
 *
 * Two levels, each count -> exclusive scan -> scatter, each sequential within a work-item,
 * so stable by construction: the MSD pre-pass (partition_count, scan, partition_scatter)
 * splits the keys by their high bits into partitions of 2^shift buckets, then partition_sort
 * counting-sorts each partition inside a cache-sized bucket range. The _photons variants
 * move the photon records along instead of writing the permutation. */
#include "cache/cache.h"


ALWAYS_INLINE uint umn(uint a, uint b) { return a < b ? a : b; }


/* Bucket of every stored photon (slots whose key is not GRID_EMPTY); grid_lo and grid_dims
 * number the cells, or are zero (hashgrid.h). Scalar loads and no float3: PoCL vectorises the
 * work-items only then (docs/PERF.md: Photon cache: sort). */
__kernel void assign_buckets(int n, float inv_w, uint num_buckets, int4 grid_lo,
                             uint4 grid_dims, __global const float *pos, __global uint *keys)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    uint k = keys[i];
    uint b = grid_bucket(grid_key(floor_sat(pos[4 * i] * inv_w), floor_sat(pos[4 * i + 1] * inv_w),
                                  floor_sat(pos[4 * i + 2] * inv_w), grid_lo, grid_dims),
                         num_buckets);
    keys[i] = k == GRID_EMPTY ? k : b;
}

/* Exclusive scan of `counts` in chunks of `chunk` elements, one work-item per chunk and three
 * passes (chunk sums, their scan by one work-item, each chunk rescanned from its offset):
 * sequential runs suit the CPU device, and nothing returns to the host in between. */
__kernel void scan_chunk_sums(__global const uint *counts, uint n, uint chunk,
                              __global uint *sums)
{
    uint c = get_global_id(0);
    uint b = c * chunk;
    if (b >= n)
        return;
    uint e = umn(b + chunk, n), acc = 0;
    for (uint j = b; j < e; ++j)
        acc += counts[j];
    sums[c] = acc;
}

__kernel void scan_sums(__global uint *sums, uint chunks)
{
    uint acc = 0;
    for (uint c = 0; c < chunks; ++c) {
        uint v = sums[c];
        sums[c] = acc;
        acc += v;
    }
}

__kernel void scan_chunks(__global const uint *counts, uint n, uint chunk,
                          __global const uint *offsets, __global uint *start)
{
    uint c = get_global_id(0);
    uint b = c * chunk;
    if (b >= n)
        return;
    uint e = umn(b + chunk, n), acc = offsets[c];
    for (uint j = b; j < e; ++j) {
        start[j] = acc;
        acc += counts[j];
    }
}

/* MSD pre-pass, count: block g (one work-item, keys [g len, (g+1) len)) counts its keys per
 * partition key >> shift in a private histogram, stored partition-major (hist[p blocks + g]),
 * so the exclusive scan of hist is each block's first slot in each partition. The extra last
 * entry is 0: its scanned value is the number of keys stored. Empty slots count into a spare
 * bin rather than branch: their pattern is random, and mispredictions cost more than the
 * increment (docs/PERF.md: Photon cache: sort). */
__kernel void partition_count(__global const uint *keys, uint n, uint len, uint shift,
                              uint parts, uint blocks, __global uint *hist)
{
    uint g = get_global_id(0);
    if (g >= blocks)
        return;
    uint h[PART_MAX + 1];
    for (uint p = 0; p <= parts; ++p)
        h[p] = 0;
    uint e = umn(g * len + len, n);
    for (uint i = g * len; i < e; ++i) {
        uint k = keys[i];
        ++h[k == GRID_EMPTY ? parts : k >> shift];
    }
    for (uint p = 0; p < parts; ++p)
        hist[p * blocks + g] = h[p];
    if (g == 0)
        hist[parts * blocks] = 0;
}

/* MSD pre-pass, scatter: each block writes (key, index) of its keys, in index order, from its
 * scanned offsets on: partitions in key order, keys in index order inside each (stable).
 * With `move`, it writes the keys' photons instead (read in slot order: no random gather
 * later), the key in the staged flux's unused w (as bits: pflux is uint4). */
ALWAYS_INLINE void partition_scatter_impl(__global const uint *keys, uint n, uint len,
                                          uint shift, uint parts, uint blocks,
                                          __global const uint *offsets, __global uint2 *pairs,
                                          bool move, __global const float4 *pos,
                                          __global const float4 *flux, __global float4 *ppos,
                                          __global uint4 *pflux)
{
    uint g = get_global_id(0);
    if (g >= blocks)
        return;
    uint o[PART_MAX];
    for (uint p = 0; p < parts; ++p)
        o[p] = offsets[p * blocks + g];
    uint e = umn(g * len + len, n);
    for (uint i = g * len; i < e; ++i) {
        uint k = keys[i];
        if (k == GRID_EMPTY)
            continue; /* a spare-slot write instead is dearer: both cores write that line */
        uint j = o[k >> shift]++;
        if (move) {
            uint4 f = as_uint4(flux[i]);
            f.w = k;
            ppos[j] = pos[i];
            pflux[j] = f;
        } else {
            pairs[j] = (uint2)(k, i);
        }
    }
}

__kernel void partition_scatter(__global const uint *keys, uint n, uint len, uint shift,
                                uint parts, uint blocks, __global const uint *offsets,
                                __global uint2 *pairs)
{
    partition_scatter_impl(keys, n, len, shift, parts, blocks, offsets, pairs, false, 0, 0, 0,
                           0);
}

__kernel void partition_scatter_photons(__global const uint *keys, uint n, uint len,
                                        uint shift, uint parts, uint blocks,
                                        __global const uint *offsets,
                                        __global const float4 *pos,
                                        __global const float4 *flux, __global float4 *ppos,
                                        __global uint4 *pflux)
{
    partition_scatter_impl(keys, n, len, shift, parts, blocks, offsets, 0, true, pos, flux,
                           ppos, pflux);
}

/* Counting sort of one partition (one work-item): its 2^shift buckets' count and start
 * regions stay in cache, so count -> scan -> scatter are cache hits. The scan leaves each
 * bucket's end; the scatter walks the keys backwards and pre-decrements, which leaves start
 * behind and keeps index order inside a bucket (stable, no atomics). It writes each key's
 * index (perm), from pairs (key, index) or, for the staged photons, from the key in
 * pflux.w and the photon's own staged index (photon_rows then gathers inside the
 * partition's range: from cache, where moving the 32-byte records here cost more). */
ALWAYS_INLINE void partition_sort_impl(__global const uint2 *pairs,
                                       __global const uint4 *pflux,
                                       __global const uint *offsets, uint blocks, uint shift,
                                       uint parts, uint num_buckets, __global uint *count,
                                       __global uint *start, __global uint *perm)
{
    uint p = get_global_id(0);
    if (p >= parts)
        return;
    uint b0 = p << shift, w = umn(num_buckets - b0, 1u << shift);
    uint ps = offsets[p * blocks], pe = offsets[(p + 1) * blocks];
    __global uint *c = count + b0, *s = start + b0;
    for (uint j = 0; j < w; ++j)
        c[j] = 0;
    for (uint i = ps; i < pe; ++i)
        ++c[(pflux ? pflux[i].w : pairs[i].x) - b0];
    uint acc = ps;
    for (uint j = 0; j < w; ++j) {
        acc += c[j];
        s[j] = acc;
    }
    for (uint i = pe; i-- > ps;) {
        if (pflux) {
            perm[--s[pflux[i].w - b0]] = i;
        } else {
            uint2 q = pairs[i];
            perm[--s[q.x - b0]] = q.y;
        }
    }
}

/* The cache's layout (hashgrid.h) from the staged records in sorted order, one photon per
 * work-item: scalar loads and no float3, so PoCL vectorises the work-items (cheaper than
 * scattering the photons' stores inside partition_sort; docs/PERF.md: Photon cache: sort).
 * An infinite flux (emission near float32's limit) is stored as FLT_MAX: a lookup multiplies
 * every loaded photon's flux by its weight, zero for photons it does not count, and 0 x Inf
 * is NaN. */
ALWAYS_INLINE float finite_flux(float f) { return f > FLT_MAX ? FLT_MAX : f; }

__kernel void photon_rows(int m, __global const uint *perm, __global const float *ppos,
                          __global const float *pflux, uint stride, float inv_w, int4 grid_lo,
                          uint4 grid_dims, __global float *out)
{
    int j = get_global_id(0);
    if (j >= m)
        return;
    uint i = perm[j];
    float x, y, z;
    oct_decode(as_uint(ppos[4 * i + 3]), &x, &y, &z);
    float il = 1.0f / SQRT(x * x + y * y + z * z);
    out[4 * j] = finite_flux(pflux[4 * i]);
    out[4 * j + 1] = finite_flux(pflux[4 * i + 1]);
    out[4 * j + 2] = finite_flux(pflux[4 * i + 2]);
    out[4 * j + 3] = 0.0f;
    __global float *g = out + 4 * stride;
    g[j] = ppos[4 * i];
    g[stride + j] = ppos[4 * i + 1];
    g[2 * stride + j] = ppos[4 * i + 2];
    g[3 * stride + j] = x * il;
    g[4 * stride + j] = y * il;
    g[5 * stride + j] = z * il;
    g[6 * stride + j] = as_float(grid_cell_id(floor_sat(ppos[4 * i] * inv_w),
                                              floor_sat(ppos[4 * i + 1] * inv_w),
                                              floor_sat(ppos[4 * i + 2] * inv_w), grid_lo,
                                              grid_dims));
}

__kernel void partition_sort(__global const uint2 *pairs, __global const uint *offsets,
                             uint blocks, uint shift, uint parts, uint num_buckets,
                             __global uint *count, __global uint *start, __global uint *perm)
{
    partition_sort_impl(pairs, 0, offsets, blocks, shift, parts, num_buckets, count, start,
                        perm);
}

__kernel void partition_sort_photons(__global const uint4 *pflux, __global const uint *offsets,
                                     uint blocks, uint shift, uint parts, uint num_buckets,
                                     __global uint *count, __global uint *start,
                                     __global uint *perm)
{
    partition_sort_impl(0, pflux, offsets, blocks, shift, parts, num_buckets, count, start,
                        perm);
}

/* Cache radiance at query points (unit normals n, reflectances rho): the renderer's lookup. */
__kernel void lookup_points(int n, __global const float4 *x, __global const float4 *nrm,
                            __global const float4 *rho, CACHE_PARAMS, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Cache c = {CACHE_NAMES};
    out[i] = (float4)(cache_radiance(&c, x[i].xyz, nrm[i].xyz, rho[i].xyz), 0.0f);
}

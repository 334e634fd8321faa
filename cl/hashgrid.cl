/* hashgrid.cl - stable counting sort of photons into hash-grid buckets, and cache lookups
 * for tests and benchmarks (host: clcache/cache.py).
 *
 * count_keys (atomics; each key's rank in its bucket) -> exclusive scan of the counts
 * (scan_chunk_sums, host, scan_chunks) -> scatter_keys (start + rank, no atomics) ->
 * sort_segments (restores index order inside each bucket, so the result equals a stable
 * argsort and does not depend on scheduling) -> gather. */
#include "cache.h"


/* Bucket of every stored photon (slots whose key is not GRID_EMPTY). */
__kernel void assign_buckets(int n, float inv_w, uint num_buckets,
                             __global const float4 *pos, __global uint *keys)
{
    int i = get_global_id(0);
    if (i < n && keys[i] != GRID_EMPTY)
        keys[i] = grid_bucket(grid_cell(pos[i].xyz, inv_w), num_buckets);
}

/* Count per bucket; the atomic's old value is the key's rank among its bucket's keys (in
 * scheduling order: sort_segments restores index order), so the scatter needs no atomics. */
__kernel void count_keys(__global const uint *keys, int n, __global uint *counts,
                         __global uint *rank)
{
    int i = get_global_id(0);
    if (i < n && keys[i] != GRID_EMPTY)
        rank[i] = atomic_inc(&counts[keys[i]]);
}

/* Exclusive scan of `counts` in chunks of `chunk` elements, one work-item per chunk and two
 * passes (chunk sums, then each chunk rescanned from its offset): sequential runs suit the CPU
 * device. The host scans the few chunk sums in between. */
__kernel void scan_chunk_sums(__global const uint *counts, uint n, uint chunk,
                              __global uint *sums)
{
    uint c = get_global_id(0);
    uint b = c * chunk;
    if (b >= n)
        return;
    uint e = min(b + chunk, n), acc = 0;
    for (uint j = b; j < e; ++j)
        acc += counts[j];
    sums[c] = acc;
}

__kernel void scan_chunks(__global const uint *counts, uint n, uint chunk,
                          __global const uint *offsets, __global uint *start)
{
    uint c = get_global_id(0);
    uint b = c * chunk;
    if (b >= n)
        return;
    uint e = min(b + chunk, n), acc = offsets[c];
    for (uint j = b; j < e; ++j) {
        start[j] = acc;
        acc += counts[j];
    }
}

__kernel void scatter_keys(__global const uint *keys, int n, __global const uint *start,
                           __global const uint *rank, __global uint *perm)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    uint k = keys[i];
    if (k != GRID_EMPTY)
        perm[start[k] + rank[i]] = (uint)i;
}

inline void sift_down(__global uint *a, uint root, uint end)
{
    for (;;) {
        uint child = 2 * root + 1;
        if (child >= end)
            return;
        if (child + 1 < end && a[child + 1] > a[child])
            ++child;
        if (a[root] >= a[child])
            return;
        uint t = a[root];
        a[root] = a[child];
        a[child] = t;
        root = child;
    }
}

/* Sort each bucket's slot indices ascending: insertion sort for short buckets (nearly all),
 * heapsort beyond, so even every photon in one bucket sorts in O(n log n). */
__kernel void sort_segments(__global const uint *start, __global const uint *count, uint nb,
                            __global uint *perm)
{
    uint b = get_global_id(0);
    if (b >= nb)
        return;
    uint c = count[b];
    if (c < 2)
        return;
    __global uint *a = perm + start[b];
    if (c <= 16) {
        for (uint i = 1; i < c; ++i) {
            uint v = a[i];
            uint j = i;
            for (; j > 0 && a[j - 1] > v; --j)
                a[j] = a[j - 1];
            a[j] = v;
        }
        return;
    }
    for (uint r = c / 2; r-- > 0;)
        sift_down(a, r, c);
    for (uint end = c - 1; end > 0; --end) {
        uint t = a[0];
        a[0] = a[end];
        a[end] = t;
        sift_down(a, 0, end);
    }
}

__kernel void gather_photons(__global const uint *perm, int m, __global const float4 *in_pos,
                             __global const float4 *in_flux, __global float4 *out_pos,
                             __global float4 *out_flux)
{
    int j = get_global_id(0);
    if (j >= m)
        return;
    uint i = perm[j];
    out_pos[j] = in_pos[i];
    out_flux[j] = in_flux[i];
}

/* Cache radiance at query points (unit normals n, reflectances rho): the renderer's lookup. */
__kernel void lookup_points(int n, __global const float4 *x, __global const float4 *nrm,
                            __global const float4 *rho, __global const uint *start,
                            __global const uint *count, __global const float4 *pos,
                            __global const float4 *flux, float4 params, uint num_buckets,
                            __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Cache c = {start, count, pos, flux, params, num_buckets};
    out[i] = (float4)(cache_radiance(&c, x[i].xyz, nrm[i].xyz, rho[i].xyz), 0.0f);
}

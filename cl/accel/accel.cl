/* accel.cl - ray queries for clcache/accel/accel.py (tests, benchmarks, Python API).
 * The renderer calls the same trace_pair from wavefront.cl (two rays per work-item), and
 * trace8 for its camera rays (intersect_coherent here); in a small mesh (BVH_FLAT) every
 * kernel takes eight rays a work-item (Accel.work_items), as extend and shadow do. */
#include "accel/traverse.h"

/* Closest hits: two rays a work-item, or in a small mesh (BVH_FLAT) eight, in the
 * work-group's order of their dominant axes, as the renderer's extend takes them. */
__kernel FLAT_WG void intersect_rays(__global const float4 *orig, __global const float4 *dir,
                                     __global const float8 *nodes, __global const float *tris,
                                     __global float *out_t, __global int *out_slot, int n)
{
#if BVH_FLAT
    KZ_SORT_LOCALS
    int ray[8];
    Ray r[8];
    Hit h[8];
    int count = sorted_rays8(0, n, orig, dir, ids, kzs, sorted, ray, r, h);
    if (count == 0)
        return;
    trace8(nodes, tris, r, h, count);
    for (int l = 0; l < count; ++l) {
        out_t[ray[l]] = h[l].slot >= 0 ? h[l].t : INFINITY;
        out_slot[ray[l]] = h[l].slot;
    }
#else
    int i, j;
    bool two;
    if (!ray_pair(n, &i, &j, &two))
        return;
    Ray r0 = make_ray(orig[i].xyz, dir[i].xyz), r1 = make_ray(orig[j].xyz, dir[j].xyz);
    Hit h0, h1;
    h0.t = orig[i].w;
    h1.t = orig[j].w;
    h0.slot = h1.slot = -1;
    trace_pair(nodes, tris, &r0, &h0, &r1, &h1, two, false);
    out_t[i] = h0.slot >= 0 ? h0.t : INFINITY;
    out_slot[i] = h0.slot;
    if (two) {
        out_t[j] = h1.slot >= 0 ? h1.t : INFINITY;
        out_slot[j] = h1.slot;
    }
#endif
}

/* Any hits: two rays a work-item, or in a small mesh (BVH_FLAT) eight, in the work-group's
 * order of their dominant axes, as the renderer's shadow takes them. */
__kernel FLAT_WG void occluded_rays(__global const float4 *orig, __global const float4 *dir,
                                    __global const float8 *nodes, __global const float *tris,
                                    __global uchar *out, int n)
{
#if BVH_FLAT
    KZ_SORT_LOCALS
    int ray[8];
    Ray r[8];
    Hit h[8];
    int count = sorted_rays8(0, n, orig, dir, ids, kzs, sorted, ray, r, h);
    if (count == 0)
        return;
    int occ = occluded8(nodes, tris, r, h, count);
    for (int l = 0; l < count; ++l)
        out[ray[l]] = (occ >> l) & 1;
#else
    int i, j;
    bool two;
    if (!ray_pair(n, &i, &j, &two))
        return;
    Ray r0 = make_ray(orig[i].xyz, dir[i].xyz), r1 = make_ray(orig[j].xyz, dir[j].xyz);
    Hit h0, h1;
    h0.t = orig[i].w;
    h1.t = orig[j].w;
    int occ = trace_pair(nodes, tris, &r0, &h0, &r1, &h1, two, true);
    out[i] = occ & 1;
    if (two)
        out[j] = occ >> 1;
#endif
}

/* Closest hits of coherent rays (e.g. a camera's, neighbouring pixels in neighbouring
 * entries): rays 8i .. 8i + 7 per work-item (a short last group repeats its last ray), traced
 * by trace8 as one packet where they are coherent (else as in intersect_rays, but in entry
 * order). Host: ceil(n / 8) work-items. */
__kernel void intersect_coherent(__global const float4 *orig, __global const float4 *dir,
                                 __global const float8 *nodes, __global const float *tris,
                                 __global float *out_t, __global int *out_slot, int n)
{
    int b = 8 * get_global_id(0);
    if (b >= n)
        return;
    int count = mni(8, n - b);
    Ray r[8];
    Hit h[8];
    for (int l = 0; l < 8; ++l) {
        int i = b + mni(l, count - 1);
        r[l] = make_ray(orig[i].xyz, dir[i].xyz);
        h[l].t = orig[i].w; /* tmax travels in origin.w */
        h[l].slot = -1;
    }
    trace8(nodes, tris, r, h, count);
    for (int l = 0; l < count; ++l) {
        out_t[b + l] = h[l].slot >= 0 ? h[l].t : INFINITY;
        out_slot[b + l] = h[l].slot;
    }
}

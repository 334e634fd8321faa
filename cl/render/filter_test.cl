/* filter_test.cl - test kernels: filter.h's samples for pixel (0, 0), and the camera samples'
 * positions that splatting reads (tests/test_filters.py). */
#include "render/filter.h"

#if PIXEL_FILTER && !FILTER_SPLAT
/* Sample i: out[i] = (x - 0.5, y - 0.5, weight, 0), the offset from the pixel's centre. */
__kernel void filter_samples(int n, ulong seed, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    ulong st = rng_seed(seed, (ulong)i, 0ul);
    float w;
    float2 p = filter_sample(&st, 0, 0, &w);
    out[i] = (float4)(p.x - 0.5f, p.y - 0.5f, w, 0.0f);
}
#endif

/* Where generate put sample s0 + s of pixel q (q < npix, s < ns) within the pixel, as
 * accumulate finds it again: out[s * npix + q] = (jx, jy). */
__kernel void pixel_jitters(int npix, int ns, int s0, ulong seed, __global float2 *out)
{
    int i = get_global_id(0);
    if (i >= npix * ns)
        return;
    ulong st = rng_seed(seed, (ulong)(i % npix), (ulong)(s0 + i / npix));
    out[i] = pixel_jitter(&st);
}

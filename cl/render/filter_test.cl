/* filter_test.cl - test kernel: filter.h's samples for pixel (0, 0) (tests/test_filters.py). */
#include "render/filter.h"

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

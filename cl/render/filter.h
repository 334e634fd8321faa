/* filter.h - the pixel filter a scene asks for (clcache/render/filters.py), applied one of
 * the two ways the reference renderers do:
 * - splatting (FILTER_SPLAT: Mitsuba 3, pbrt-v3): a camera sample lies uniformly in its pixel
 *   (pixel_jitter), and the film's accumulate adds it, weighted by the filter at its offset,
 *   to every pixel within the radius; a pixel is its weighted sum over its sum of weights.
 * - sampling (pbrt-v4): the offset from the pixel's centre is drawn from the filter itself,
 *   per axis (every filter here is separable), so each sample carries weight FILTER_WEIGHT x
 *   its sign, which is 1 wherever the filter is >= 0, and counts for its own pixel alone.
 * Both have the filter-weighted mean as their expected pixel; splatting correlates
 * neighbours and is the less noisy (docs/PERF.md: Pixel filters). Compiled only when the
 * filter is not the unit box.
 * -D: PIXEL_FILTER (FILTER_BOX / FILTER_TENT / FILTER_GAUSSIAN / FILTER_MITCHELL, from
 * core/layouts.h), FILTER_RX, FILTER_RY (radii in pixels), FILTER_SIGMA, FILTER_B, FILTER_C;
 * splatting: FILTER_SPLAT, FILTER_NX, FILTER_NY (the farthest pixel a sample reaches, per
 * axis); sampling: FILTER_MAX (the largest |f| of one axis: rejection's bound),
 * FILTER_WEIGHT (the product over both axes of the integral of |f| over that of f). */
#ifndef FILTER_H
#define FILTER_H

#include "core/layouts.h"
#include "core/math.h"
#include "core/rng.h"

/* A camera sample's position within its pixel when the filter does not place it: uniform, the
 * first two numbers of the sample's stream. */
ALWAYS_INLINE float2 pixel_jitter(ulong *st)
{
    return rng_float2(st);
}

#if PIXEL_FILTER == FILTER_BOX
ALWAYS_INLINE float filter_1d(float x, float r)
{
    return absf(x) <= r ? 1.0f : 0.0f;
}
#elif PIXEL_FILTER == FILTER_TENT
ALWAYS_INLINE float filter_1d(float x, float r)
{
    return mx(0.0f, r - absf(x));
}
#elif PIXEL_FILTER == FILTER_GAUSSIAN
ALWAYS_INLINE float filter_1d(float x, float r)
{
    float k = -0.5f / (FILTER_SIGMA * FILTER_SIGMA);
    return mx(0.0f, exp(k * x * x) - exp(k * r * r));
}
#elif PIXEL_FILTER == FILTER_MITCHELL
/* pbrt-v4's Mitchell1D over |x| in [0, 2] pixel-radius units: x = 2 |offset| / radius */
ALWAYS_INLINE float filter_1d(float x, float r)
{
    x = absf(2.0f * x / r);
    const float b = FILTER_B, c = FILTER_C;
    if (x > 2.0f)
        return 0.0f;
    if (x > 1.0f)
        return ((-b - 6.0f * c) * x * x * x + (6.0f * b + 30.0f * c) * x * x +
                (-12.0f * b - 48.0f * c) * x + (8.0f * b + 24.0f * c)) * (1.0f / 6.0f);
    return ((12.0f - 9.0f * b - 6.0f * c) * x * x * x + (-18.0f + 12.0f * b + 6.0f * c) * x * x +
            (6.0f - 2.0f * b)) * (1.0f / 6.0f);
}
#endif

#if PIXEL_FILTER && !FILTER_SPLAT
/* One axis: an offset in [-r, r] drawn with density |f| / integral |f|; *sign gets f's. */
ALWAYS_INLINE float filter_offset(ulong *st, float r, float *sign)
{
    float u = rng_float(st);
    *sign = 1.0f;
#if PIXEL_FILTER == FILTER_BOX
    return r * (2.0f * u - 1.0f);
#elif PIXEL_FILTER == FILTER_TENT
    /* the inverse of the tent's CDF, each half a quadratic */
    return u < 0.5f ? r * (SQRT(2.0f * u) - 1.0f) : r * (1.0f - SQRT(2.0f - 2.0f * u));
#else
    /* rejection under the bound FILTER_MAX: exact for any shape; gaussian and mitchell accept
       about 40 % and 30 % of tries. The bound on tries keeps a kernel's loop finite; past it
       (a chance below 1e-10) the last try is kept. */
    float x = r * (2.0f * u - 1.0f), f = filter_1d(x, r);
    for (int k = 0; k < 64 && rng_float(st) * FILTER_MAX >= absf(f); ++k) {
        x = r * (2.0f * rng_float(st) - 1.0f);
        f = filter_1d(x, r);
    }
    *sign = f < 0.0f ? -1.0f : 1.0f;
    return x;
#endif
}

/* The camera sample's position within the image, in pixels, and its weight. */
ALWAYS_INLINE float2 filter_sample(ulong *st, int px, int py, float *weight)
{
    float sx, sy;
    float dx = filter_offset(st, FILTER_RX, &sx);
    float dy = filter_offset(st, FILTER_RY, &sy);
    *weight = FILTER_WEIGHT * sx * sy;
    return (float2)((float)px + 0.5f + dx, (float)py + 0.5f + dy);
}
#endif

#endif

/* sampling.h - the one sampling library: warps of uniform numbers and MIS weights.
 * Every pdf here is returned beside its sample so the pairing cannot drift. */
#ifndef CLCACHE_SAMPLING_H
#define CLCACHE_SAMPLING_H
#include "math.h"

#define PI_F 3.14159265358979323846f
#define INV_PI_F 0.31830988618379067154f

/* Orthonormal basis around unit n (Duff et al. 2017, branchless). */
ALWAYS_INLINE void onb(float3 n, float3 *s, float3 *t)
{
    float sign = as_int(n.z) < 0 ? -1.0f : 1.0f; /* copysign(1, n.z) */
    float a = -1.0f / (sign + n.z);
    float b = n.x * n.y * a;
    *s = (float3)(1.0f + sign * n.x * n.x * a, sign * b, -sign * n.x);
    *t = (float3)(b, sign + n.y * n.y * a, -n.y);
}

/* (cos t, sin t) for |t| <= pi/4: Taylor polynomials to t^8 / t^9, error < 4e-9, below
 * float rounding; inline, where PoCL's cos/sin are library calls. */
ALWAYS_INLINE float2 cos_sin_quarter(float t)
{
    float t2 = t * t;
    float c = 1.0f + t2 * (-0.5f + t2 * (1.0f / 24 + t2 * (-1.0f / 720 + t2 * (1.0f / 40320))));
    float s = t * (1.0f + t2 * (-1.0f / 6 + t2 * (1.0f / 120 + t2 * (-1.0f / 5040 +
                                                                       t2 * (1.0f / 362880)))));
    return (float2)(c, s);
}

/* Concentric map of [0,1)^2 to the unit disk (Shirley & Chiu). Its angle is pi/4 * ratio
 * (|ratio| <= 1) or pi/2 minus that, so a quarter-range cos/sin suffices. */
ALWAYS_INLINE float2 sample_disk_concentric(float2 u)
{
    float2 o = 2.0f * u - 1.0f;
    if (o.x == 0.0f && o.y == 0.0f)
        return (float2)(0.0f, 0.0f);
    if (absf(o.x) > absf(o.y)) {
        float2 cs = cos_sin_quarter((PI_F / 4.0f) * (o.y / o.x));
        return o.x * cs;
    }
    float2 cs = cos_sin_quarter((PI_F / 4.0f) * (o.x / o.y)); /* angle pi/2 - t */
    return o.y * (float2)(cs.y, cs.x);
}

/* Cosine-weighted direction about unit n; pdf = cos / pi (solid angle). */
ALWAYS_INLINE float3 sample_cosine_hemisphere(float3 n, float2 u, float *pdf)
{
    float2 d = sample_disk_concentric(u);
    float z = SQRT(mx(0.0f, 1.0f - d.x * d.x - d.y * d.y));
    float3 s, t;
    onb(n, &s, &t);
    *pdf = z * INV_PI_F;
    return d.x * s + d.y * t + z * n;
}

/* Uniform barycentrics (b1, b2) on a triangle (pbrt-v4's square-root warp). */
ALWAYS_INLINE float2 sample_triangle(float2 u)
{
    float su = SQRT(u.x);
    return (float2)(u.y * su, 1.0f - su);
}

/* Index i with cdf[i] <= u < cdf[i+1] for a normalised cdf of n+1 entries (cdf[0] = 0). */
ALWAYS_INLINE int sample_cdf(__global const float *cdf, int n, float u)
{
    int lo = 0, hi = n;
    while (hi - lo > 1) {
        int mid = (lo + hi) >> 1;
        if (cdf[mid] <= u)
            lo = mid;
        else
            hi = mid;
    }
    return lo;
}

/* Power heuristic (beta = 2) weight of a strategy with pdf a against one with pdf b. */
ALWAYS_INLINE float power_heuristic(float a, float b)
{
    if (!(a > 0.0f))
        return 0.0f;
    float r = b / a; /* ratio form: a*a would overflow for pdfs beyond 1e19 */
    return 1.0f / (1.0f + r * r);
}

#endif

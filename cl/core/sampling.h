/* sampling.h - the one sampling library: warps of uniform numbers and MIS weights.
 * Every pdf here is returned beside its sample so the pairing cannot drift. Device-only:
 * included by bsdf.h and lights.h (clcache/core/device.py assembles the programs). */
#ifndef CLCACHE_SAMPLING_H
#define CLCACHE_SAMPLING_H
#include "core/math.h"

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
 * (|ratio| <= 1) or pi/2 minus that, so a quarter-range cos/sin suffices. Which coordinate
 * is larger is a coin flip: vector-mask selects, no branch (docs/PERF.md: Render). */
ALWAYS_INLINE float2 sample_disk_concentric(float2 u)
{
    float2 o = 2.0f * u - 1.0f;
    if (o.x == 0.0f && o.y == 0.0f)
        return (float2)(0.0f, 0.0f);
    int2 xm = (int2)(-(absf(o.x) > absf(o.y)));
    float2 nd = xm ? o.yx : o; /* (numerator, denominator): the smaller over the larger */
    float2 cs = cos_sin_quarter((PI_F / 4.0f) * (nd.x / nd.y));
    return nd.y * (xm ? cs : cs.yx); /* the angle is pi/2 - t when y is the larger */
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

/* Power heuristic (beta = 2) weight of a strategy with pdf p against one with pdf q, from
 * r = q / p: 1 / (1 + r^2) squares no pdf (p * p would overflow beyond 1e19), and callers
 * often form r with one division from the pdfs' own factors (wavefront.cl). */
ALWAYS_INLINE float power_heuristic_ratio(float r)
{
    return 1.0f / (1.0f + r * r);
}


/* Cosine-weighted direction about +z of a local shading frame; pdf = cos / pi. */
ALWAYS_INLINE float3 sample_cosine_local(float2 u, float *pdf)
{
    float2 d = sample_disk_concentric(u);
    float z = SQRT(mx(0.0f, 1.0f - d.x * d.x - d.y * d.y));
    *pdf = z * INV_PI_F;
    return (float3)(d.x, d.y, z);
}

/* (cos, sin) of 2 pi u for u in [0, 1] (any real u works): the nearest quarter turn k is
 * taken out, the rest (|t| <= pi/4) goes to cos_sin_quarter, and the result is rotated
 * back by k * 90 degrees. Inline, where PoCL's cos/sin are library calls. */
ALWAYS_INLINE float2 cos_sin_2pi(float u)
{
    float q = FLOOR(4.0f * u + 0.5f);
    float2 cs = cos_sin_quarter((2.0f * PI_F) * (u - 0.25f * q));
    int k = (int)q & 3;
    if (k == 1)
        return (float2)(-cs.y, cs.x);
    if (k == 2)
        return (float2)(-cs.x, -cs.y);
    if (k == 3)
        return (float2)(cs.y, -cs.x);
    return cs;
}

/* A direction uniform in the cone of cosine cos_max about unit axis (-1: the whole sphere)
 * and its solid-angle pdf. */
ALWAYS_INLINE float3 sample_cone(float3 axis, float cos_max, float2 u, float *pdf)
{
    float ct = 1.0f - u.x * (1.0f - cos_max);
    float st = SQRT(mx(0.0f, 1.0f - ct * ct));
    float2 cs = cos_sin_2pi(u.y);
    float3 s, t;
    onb(axis, &s, &t);
    *pdf = 1.0f / (2.0f * PI_F * (1.0f - cos_max));
    return st * cs.x * s + st * cs.y * t + ct * axis;
}

/* -- microfacet distributions (local frame, z = macro normal) -----------------------------
 * Anisotropic Trowbridge-Reitz/GGX and Beckmann with roughness alpha_x, alpha_y along x, y
 * (pbrt-v3 sec. 8.4; Heitz 2014 "Understanding the masking-shadowing function"). Compiled
 * for the materials that use them (MAT_MICROFACET: the kinds of bsdf.h with such lobes). */
#define MAT_MICROFACET \
    (MAT_CONDUCTOR || MAT_SUBSTRATE || MAT_PLASTIC || MAT_ROUGHPLASTIC || MAT_ROUGH_DIELECTRIC || \
     MAT_UBER || MAT_COATEDDIFFUSE || MAT_COATEDCONDUCTOR)
#if MAT_MICROFACET

/* m.x^2/ax^2 + m.y^2/ay^2: the slope term, over cos^2 theta_m, of both distributions */
ALWAYS_INLINE float mf_slope2(float3 m, float ax, float ay)
{
    float x = m.x / ax, y = m.y / ay;
    return x * x + y * y;
}

/* Distribution of normals D(m), m a unit vector (0 below the macro surface). */
ALWAYS_INLINE float mf_d(float3 m, float ax, float ay, bool beckmann)
{
    if (m.z <= 0.0f)
        return 0.0f;
    float z2 = m.z * m.z;
    float s = mf_slope2(m, ax, ay);
    if (beckmann)
        return exp(-s / z2) / (PI_F * ax * ay * z2 * z2);
    float k = s + z2; /* cos^4 (1 + tan^2 (cos^2 phi / ax^2 + sin^2 phi / ay^2))^2 */
    return 1.0f / (PI_F * ax * ay * k * k);
}

/* Smith's Lambda(w): G1(w) = 1 / (1 + Lambda(w)). Beckmann uses the rational fit of Walter
 * et al. 2007 (as pbrt-v3 and Mitsuba 3 do). */
ALWAYS_INLINE float mf_lambda(float3 w, float ax, float ay, bool beckmann)
{
    float z2 = w.z * w.z;
    float t2 = (ax * ax * w.x * w.x + ay * ay * w.y * w.y); /* alpha^2 tan^2 theta * z2 */
    if (!(z2 > 0.0f))
        return INFINITY;
    if (beckmann) {
        if (!(t2 > 0.0f))
            return 0.0f;
        float a = SQRT(z2 / t2); /* 1 / (alpha tan theta) */
        if (a >= 1.6f)
            return 0.0f;
        return (1.0f - 1.259f * a + 0.396f * a * a) / (3.535f * a + 2.181f * a * a);
    }
    return 0.5f * (SQRT(1.0f + t2 / z2) - 1.0f);
}

/* GGX visible normals for wo (wo.z > 0): Dupuy & Benyoub 2023 (spherical caps), the same
 * density as Heitz 2018. pdf(m) = G1(wo) max(0, wo.m) D(m) / wo.z: see pdf_ggx_visible. */
ALWAYS_INLINE float3 sample_ggx_visible(float3 wo, float ax, float ay, float2 u)
{
    float3 vh = unit3((float3)(ax * wo.x, ay * wo.y, wo.z));
    float2 cs = cos_sin_2pi(u.x);
    float z = FMA(1.0f - u.y, 1.0f + vh.z, -vh.z);
    float sin_t = SQRT(mx(0.0f, 1.0f - z * z));
    float3 h = (float3)(sin_t * cs.x, sin_t * cs.y, z) + vh;
    return unit3((float3)(ax * h.x, ay * h.y, mx(0.0f, h.z)));
}

ALWAYS_INLINE float pdf_ggx_visible(float3 wo, float3 m, float ax, float ay)
{
    float c = dot3(wo, m);
    if (!(c > 0.0f) || !(wo.z > 0.0f))
        return 0.0f;
    return mf_d(m, ax, ay, false) * c / ((1.0f + mf_lambda(wo, ax, ay, false)) * wo.z);
}

/* Beckmann normals with density D(m) cos theta_m (pbrt-v3's sampleVisibleArea = false):
 * azimuth tan phi = (ay/ax) tan(2 pi u.y) with its quadrant kept, then
 * tan^2 theta = -log(1 - u.x) / (cos^2 phi / ax^2 + sin^2 phi / ay^2). */
ALWAYS_INLINE float3 sample_beckmann_normal(float ax, float ay, float2 u)
{
    float2 cs = cos_sin_2pi(u.y);
    float2 d = (float2)(ax * cs.x, ay * cs.y);
    float dl = SQRT(d.x * d.x + d.y * d.y);
    d *= 1.0f / dl;
    float k = d.x * d.x / (ax * ax) + d.y * d.y / (ay * ay);
    float tan2 = -log(1.0f - u.x) / k;
    float c = 1.0f / SQRT(1.0f + tan2);
    float s = SQRT(mx(0.0f, 1.0f - c * c));
    return (float3)(s * d.x, s * d.y, c);
}

ALWAYS_INLINE float pdf_beckmann_normal(float3 m, float ax, float ay)
{
    return mf_d(m, ax, ay, true) * m.z;
}

#endif /* MAT_MICROFACET */

#endif

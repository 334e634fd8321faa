/* geometry.h - rays, the slab test, the watertight triangle test and robust ray offsets.
 *
 * Precision policy (float32 on the device):
 * - Triangles are tested with the watertight algorithm of Woop, Benthin & Wald (2013), as in
 *   pbrt-v4: vertices are translated to the ray origin, permuted so the dominant direction axis
 *   is z and sheared; edge functions use an FMA difference of products. Rays through shared
 *   edges or vertices cannot slip between triangles.
 * - Box tests clamp zero direction components (of either sign) to a tiny magnitude so 0 * inf
 *   never makes a NaN (so plain comparisons are exact min/max there), and widen the far
 *   distance by 2*gamma(3) so flat boxes are hit.
 * - New rays leave a surface from a point offset along the geometric normal by a distance
 *   relative to the point's own coordinates (256 ulps, Waechter & Binder 2019), and by a
 *   fraction of the scene size near the origin, so the offset scales with the scene: a scene
 *   scaled by 1e-4 or 1e6 self-intersects no more than at scale 1.
 * - Denormals are flushed (-cl-denorms-are-zero, clcache/device.py): integer fields stored in
 *   float4 w lanes would otherwise put denormals through the float3 SIMD lanes.
 * - Divisions: 1/d.z in the shear is safe because |d.z| is the largest component of a
 *   non-zero direction; 1/det is taken only after det != 0 is checked. */
#ifndef CLCACHE_GEOMETRY_H
#define CLCACHE_GEOMETRY_H
#include "math.h"

#define GAMMA3 (3.0f * 0x1p-24f / (1.0f - 3.0f * 0x1p-24f))

typedef struct {
    float3 o, d, inv_d;
    float3 ds;   /* permuted, sheared direction for the watertight test */
    int kz;      /* axis of the largest |d| component */
} Ray;

ALWAYS_INLINE float3 permute_kz(float3 v, int kz)
{
    return kz == 0 ? v.yzx : (kz == 1 ? v.zxy : v);
}

ALWAYS_INLINE Ray make_ray(float3 o, float3 d)
{
    Ray r;
    r.o = o;
    r.d = d;
    float3 a = abs3(d);
    /* the sign bit keeps -0 negative: a -0 component becomes -1e-30 */
    float3 dc = (float3)(a.x < 1e-30f ? (as_int(d.x) < 0 ? -1e-30f : 1e-30f) : d.x,
                         a.y < 1e-30f ? (as_int(d.y) < 0 ? -1e-30f : 1e-30f) : d.y,
                         a.z < 1e-30f ? (as_int(d.z) < 0 ? -1e-30f : 1e-30f) : d.z);
    r.inv_d = 1.0f / dc;
    r.kz = (a.x > a.y) ? (a.x > a.z ? 0 : 2) : (a.y > a.z ? 1 : 2);
    float3 dp = permute_kz(d, r.kz);
    /* ds = (Sx, Sy, Sz): shear coefficients */
    r.ds = (float3)(-dp.x / dp.z, -dp.y / dp.z, 1.0f / dp.z);
    return r;
}

/* Entry distance of the ray into box [lo, hi] within (0, tmax], or INFINITY on a miss. */
ALWAYS_INLINE float box_hit(const Ray *r, float3 lo, float3 hi, float tmax)
{
    float3 t0 = (lo - r->o) * r->inv_d;
    float3 t1 = (hi - r->o) * r->inv_d;
    float tnear = mx(mx(mn(t0.x, t1.x), mn(t0.y, t1.y)), mx(mn(t0.z, t1.z), 0.0f));
    float tfar = mn(mn(mx(t0.x, t1.x), mx(t0.y, t1.y)), mn(mx(t0.z, t1.z), tmax));
    return tnear <= tfar * (1.0f + 2.0f * GAMMA3) ? tnear : INFINITY;
}

/* Entry distances into two boxes at once (a BVH node's children), with float8 lanes
 * (x, y, z, -) for each: one set of SIMD operations instead of two scalar box tests. */
ALWAYS_INLINE float2 box_hit2(const Ray *r, float4 alo, float4 ahi, float4 blo, float4 bhi,
                              float tmax)
{
    float8 o = (float8)(r->o, 0.0f, r->o, 0.0f);
    float8 inv = (float8)(r->inv_d, 0.0f, r->inv_d, 0.0f);
    float8 t0 = ((float8)(alo, blo) - o) * inv;
    float8 t1 = ((float8)(ahi, bhi) - o) * inv;
    float8 tn = t0 < t1 ? t0 : t1;
    float8 tf = t0 < t1 ? t1 : t0;
    float na = mx(mx(tn.s0, tn.s1), mx(tn.s2, 0.0f)), nb = mx(mx(tn.s4, tn.s5), mx(tn.s6, 0.0f));
    float fa = mn(mn(tf.s0, tf.s1), mn(tf.s2, tmax)), fb = mn(mn(tf.s4, tf.s5), mn(tf.s6, tmax));
    const float g = 1.0f + 2.0f * GAMMA3;
    return (float2)(na <= fa * g ? na : INFINITY, nb <= fb * g ? nb : INFINITY);
}

ALWAYS_INLINE float diff_of_products(float a, float b, float c, float d)
{
    float cd = c * d;
    float err = FMA(-c, d, cd);
    float dop = FMA(a, b, -cd);
    return dop + err;
}

/* Watertight ray/triangle test. On a hit with 0 < t < *tmax, sets *tmax = t and the
 * barycentrics (b1, b2) of v1 and v2, and returns true. */
ALWAYS_INLINE bool tri_hit(const Ray *r, float3 v0, float3 v1, float3 v2, float *tmax, float2 *bary)
{
    float3 p0 = permute_kz(v0 - r->o, r->kz);
    float3 p1 = permute_kz(v1 - r->o, r->kz);
    float3 p2 = permute_kz(v2 - r->o, r->kz);
    float sx = r->ds.x, sy = r->ds.y, sz = r->ds.z;
    p0.x += sx * p0.z; p0.y += sy * p0.z;
    p1.x += sx * p1.z; p1.y += sy * p1.z;
    p2.x += sx * p2.z; p2.y += sy * p2.z;
    float e0 = diff_of_products(p1.x, p2.y, p1.y, p2.x);
    float e1 = diff_of_products(p2.x, p0.y, p2.y, p0.x);
    float e2 = diff_of_products(p0.x, p1.y, p0.y, p1.x);
    if ((e0 < 0.0f || e1 < 0.0f || e2 < 0.0f) && (e0 > 0.0f || e1 > 0.0f || e2 > 0.0f))
        return false;
    float det = e0 + e1 + e2;
    if (det == 0.0f)
        return false;
    float ts = (e0 * p0.z + e1 * p1.z + e2 * p2.z) * sz;
    float tm = *tmax;
    if (det < 0.0f ? (ts >= 0.0f || ts < tm * det) : (ts <= 0.0f || ts > tm * det))
        return false;
    float inv = 1.0f / det;
    float t = ts * inv;
    if (!(t > 0.0f) || !(t < tm))
        return false;
    *tmax = t;
    *bary = (float2)(e1 * inv, e2 * inv);
    return true;
}

/* x moved by 256 n ulps of its own magnitude, towards the sign of n. */
ALWAYS_INLINE float offset_ulps(float x, float n)
{
    int o = (int)(256.0f * n);
    return as_float(as_int(x) + (x < 0.0f ? -o : o));
}

/* Origin for a ray leaving point p on the side of unit normal n (n already faces the new
 * direction). scene_eps is the absolute offset used near the origin (a fraction of the
 * scene size, set by the host). */
ALWAYS_INLINE float3 offset_ray_origin(float3 p, float3 n, float scene_eps)
{
    float3 q = p + scene_eps * n; /* near the origin: an absolute offset */
    float lim = scene_eps * 2048.0f;
    return (float3)(absf(p.x) < lim ? q.x : offset_ulps(p.x, n.x),
                    absf(p.y) < lim ? q.y : offset_ulps(p.y, n.y),
                    absf(p.z) < lim ? q.z : offset_ulps(p.z, n.z));
}

#endif

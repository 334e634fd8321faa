/* geometry.h - rays, the slab test, the watertight triangle test and robust ray offsets.
 *
 * Precision policy (float32 on the device):
 * - Triangles are tested with the watertight algorithm of Woop, Benthin & Wald (2013), as in
 *   pbrt-v4: vertices are translated to the ray origin, permuted so the dominant direction axis
 *   is z and sheared; edge functions use an FMA difference of products. Rays through shared
 *   edges or vertices cannot slip between triangles.
 * - Box tests clamp zero direction components (of either sign) to a tiny magnitude so 0 * inf
 *   never makes a NaN, and widen the far distance by 2*gamma(3) so flat boxes are hit.
 * - New rays leave a surface from a point offset along the geometric normal by a distance
 *   relative to the point's own coordinates (256 ulps, Waechter & Binder 2019), and by a
 *   fraction of the scene size near the origin, so the offset scales with the scene: a scene
 *   scaled by 1e-4 or 1e6 self-intersects no more than at scale 1.
 * - Divisions: 1/d.z in the shear is safe because |d.z| is the largest component of a
 *   non-zero direction; 1/det is taken only after det != 0 is checked. */
#ifndef CLCACHE_GEOMETRY_H
#define CLCACHE_GEOMETRY_H

#define GAMMA3 (3.0f * 0x1p-24f / (1.0f - 3.0f * 0x1p-24f))

typedef struct {
    float3 o, d, inv_d;
    float3 ds;   /* permuted, sheared direction for the watertight test */
    int kz;      /* axis of the largest |d| component */
} Ray;

inline float3 permute_kz(float3 v, int kz)
{
    return kz == 0 ? v.yzx : (kz == 1 ? v.zxy : v);
}

inline Ray make_ray(float3 o, float3 d)
{
    Ray r;
    r.o = o;
    r.d = d;
    float3 a = fabs(d);
    float3 dc = select(d, copysign((float3)(1e-30f), d), a < (float3)(1e-30f));
    r.inv_d = 1.0f / dc;
    r.kz = (a.x > a.y) ? (a.x > a.z ? 0 : 2) : (a.y > a.z ? 1 : 2);
    float3 dp = permute_kz(d, r.kz);
    /* ds = (Sx, Sy, Sz): shear coefficients */
    r.ds = (float3)(-dp.x / dp.z, -dp.y / dp.z, 1.0f / dp.z);
    return r;
}

/* Entry distance of the ray into box [lo, hi] within (0, tmax], or INFINITY on a miss. */
inline float box_hit(const Ray *r, float3 lo, float3 hi, float tmax)
{
    float3 t0 = (lo - r->o) * r->inv_d;
    float3 t1 = (hi - r->o) * r->inv_d;
    float3 tn = fmin(t0, t1), tf = fmax(t0, t1);
    float tnear = fmax(fmax(tn.x, tn.y), fmax(tn.z, 0.0f));
    float tfar = fmin(fmin(tf.x, tf.y), fmin(tf.z, tmax)) * (1.0f + 2.0f * GAMMA3);
    return tnear <= tfar ? tnear : INFINITY;
}

inline float diff_of_products(float a, float b, float c, float d)
{
    float cd = c * d;
    float err = fma(-c, d, cd);
    float dop = fma(a, b, -cd);
    return dop + err;
}

/* Watertight ray/triangle test. On a hit with 0 < t < *tmax, sets *tmax = t and the
 * barycentrics (b1, b2) of v1 and v2, and returns true. */
inline bool tri_hit(const Ray *r, float3 v0, float3 v1, float3 v2, float *tmax, float2 *bary)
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

/* Origin for a ray leaving point p on the side of unit normal n (n already faces the new
 * direction). scene_eps is the absolute offset used near the origin (a fraction of the
 * scene size, set by the host). */
inline float3 offset_ray_origin(float3 p, float3 n, float scene_eps)
{
    int3 oi = convert_int3(256.0f * n);
    int3 pi = as_int3(p);
    pi = select(pi + oi, pi - oi, p < (float3)(0.0f));
    float3 pf = as_float3(pi);
    float3 near_origin = p + scene_eps * n;
    return select(pf, near_origin, fabs(p) < (float3)(scene_eps * 2048.0f));
}

#endif

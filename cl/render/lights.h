/* lights.h - diffuse area lights: emitted radiance at a hit and light sampling for NEE (host:
 * clcache/render/lights.py builds the emitters, records and cdf).
 *
 * Emissive triangles are chosen by power (luminance x area x sides) through a cdf; the point
 * is uniform on the triangle. The host stores in each emitter the resulting area density
 * pdf_area = lum(L) * sides / total_power, which is the same for every triangle of the
 * emitter, so a BSDF-sampled hit can compute the light pdf for MIS without a lookup table.
 * Emitters: 2 float4 each, (L.rgb, twosided), (pdf_area, 0, 0, 0); sampling reads the
 * per-light records below instead. */
#ifndef CLCACHE_LIGHTS_H
#define CLCACHE_LIGHTS_H
#include "core/sampling.h"
#include "core/layouts.h" /* EMITTER_ROWS, LIGHT_ROWS (clcache/core/layouts.py) */

/* point, spot, distant lights and the environment: lights without triangles (the first three
 * delta lights, which no BSDF sample can find) */
#define LIGHT_DELTA (LIGHT_POINTS || LIGHT_DISTANT || LIGHT_INFINITE)

/* Radiance leaving the emitter towards wo from a surface with unit geometric normal ng. */
ALWAYS_INLINE float3 emitted(__global const float4 *emitters, int e, float3 ng, float3 wo)
{
    float4 le = emitters[EMITTER_ROWS * e];
    bool front = dot3(ng, wo) > 0.0f;
    return (front || le.w != 0.0f) ? le.xyz : (float3)(0.0f);
}


#if LIGHT_DELTA
/* A uniform point of the disk of radius r about centre, facing axis, r beyond it: where light
 * from afar along -axis enters a bounding sphere of radius r. */
ALWAYS_INLINE float3 disk_facing(float3 centre, float3 axis, float r, float2 u)
{
    float3 s, t;
    onb(axis, &s, &t);
    float2 k = r * sample_disk_concentric(u);
    return centre + k.x * s + k.y * t + r * axis;
}
#endif

typedef struct {
    float3 p, n, le;
    float pdf_area; /* a point light's: the probability it was chosen */
    bool twosided;
#if LIGHT_DELTA
    bool point;     /* a point or spot light: n is set towards the receiver by the caller */
    bool distant;   /* a distant light: p is on a disk beyond the scene, facing the light */
    bool infinite;  /* the environment: axis is a uniform direction towards it, pdf_area
                     * the solid-angle pdf of choosing it and that direction */
    float3 axis;    /* a spot's; a distant light's direction towards it */
    float4 cone;    /* a spot's cos_total, cos_start, falloff (clcache/scene/model.py); a
                     * distant light's x: the scene's bounding radius */
#endif
} LightSample;

/* Samples a point on an emissive triangle chosen by power; false when the scene has no
 * usable light. light_rec: per light LIGHT_ROWS float4, (v0, pdf_area), (v1 - v0, twosided),
 * (v2 - v0, 0), (unit normal, 0), (L, 0) (clcache/render/lights.py: one record instead of nine
 * scattered vertex loads and the emitter's). */
ALWAYS_INLINE bool sample_light(__global const float4 *light_rec, __global const float *light_cdf,
                                int num_lights, float u, float2 ut, LightSample *ls)
{
    if (num_lights <= 0)
        return false;
    __global const float4 *r = light_rec + LIGHT_ROWS * sample_cdf(light_cdf, num_lights, u);
    float4 v0 = r[0], e1 = r[1], e2 = r[2];
    float2 bc = sample_triangle(ut);
    ls->p = v0.xyz + bc.x * e1.xyz + bc.y * e2.xyz;
    ls->n = r[3].xyz;
    ls->le = r[4].xyz;
    ls->pdf_area = v0.w;
    ls->twosided = e1.w != 0.0f;
#if LIGHT_DELTA
    ls->point = r[3].w == (float)LIGHT_KIND_POINT;
    ls->distant = r[3].w == (float)LIGHT_KIND_DISTANT;
    ls->infinite = r[3].w == (float)LIGHT_KIND_INFINITE;
    ls->axis = e1.xyz;
    ls->cone = e2;
#if LIGHT_INFINITE
    if (ls->infinite) { /* a uniform direction; p: the scene's centre (see disk_facing) */
        float pdf_dir;
        ls->axis = sample_cone((float3)(0.0f, 0.0f, 1.0f), -1.0f, ut, &pdf_dir);
        ls->pdf_area = v0.w * pdf_dir;
        ls->p = v0.xyz;
    }
#endif
    if (ls->point)
        ls->p = v0.xyz;
    if (ls->distant)
        ls->p = disk_facing(v0.xyz, ls->axis, e2.x, ut);
#endif
    return true;
}

#if LIGHT_INFINITE
/* The environment's radiance and the solid-angle pdf with which NEE picks a direction
 * towards it (its record is the last: clcache/render/lights.py). */
ALWAYS_INLINE float3 environment(__global const float4 *light_rec, int num_lights, float *pdf)
{
    __global const float4 *r = light_rec + LIGHT_ROWS * (num_lights - 1);
    *pdf = r[0].w * (0.25f * INV_PI_F);
    return r[4].xyz;
}
#endif

#if LIGHT_POINTS
/* A point light's share of its intensity towards unit w (from the light): 1 for a point
 * light, a spot's falloff between cos_start and cos_total (pbrt-v3: the 4th power of the
 * cosines' fraction; pbrt-v4: its smoothstep; Mitsuba: linear in the angle). */
ALWAYS_INLINE float spot_falloff(const LightSample *ls, float3 w)
{
    float c = dot3(ls->axis, w), ct = ls->cone.x, cs = ls->cone.y;
    int kind = (int)ls->cone.z;
    if (kind == 0 || c >= cs)
        return 1.0f;
    if (c <= ct)
        return 0.0f;
    float t = (c - ct) / (cs - ct);
    if (kind == 1)
        return (t * t) * (t * t);
    if (kind == 2)
        return t * t * (3.0f - 2.0f * t);
    float at = acos(ct);
    return (at - acos(c)) / (at - acos(cs));
}
#endif

#endif

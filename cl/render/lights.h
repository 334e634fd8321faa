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

#if LIGHT_ENVMAP
/* The environment map (clcache/render/environment.py: its layout and conventions). A world
 * direction's map coordinates (u, v) in [0, 1]^2 and *jac, its texel area's factor in the
 * direction's pdf: lat-long (u, v) = (phi / 2 pi, theta / pi), jac = 1 / (2 pi^2 sin theta);
 * pbrt-v4's equal-area square, jac = 1 / 4 pi. */
ALWAYS_INLINE float2 env_uv(__global const float *env, float3 d, float *jac)
{
    float3 m = (float3)(env[0] * d.x + env[1] * d.y + env[2] * d.z,
                        env[3] * d.x + env[4] * d.y + env[5] * d.z,
                        env[6] * d.x + env[7] * d.y + env[8] * d.z);
    m = unit3(m);
    if ((int)env[11] == ENV_LAYOUT_EQUAL_AREA) { /* Clarberg's mapping, atan exact */
        *jac = 0.25f * INV_PI_F;
        float x = absf(m.x), y = absf(m.y);
        float r = SQRT(mx(1.0f - absf(m.z), 0.0f));
        float a = mx(x, y), b = mn(x, y);
        float phi = a > 0.0f ? atan(b / a) * (2.0f * INV_PI_F) : 0.0f;
        phi = x < y ? 1.0f - phi : phi;
        float v = phi * r, u = r - v;
        if (m.z < 0.0f) {
            float t = u;
            u = 1.0f - v;
            v = 1.0f - t;
        }
        u = m.x < 0.0f ? -u : u;
        v = m.y < 0.0f ? -v : v;
        return (float2)(0.5f * (u + 1.0f), 0.5f * (v + 1.0f));
    }
    float r = SQRT(m.x * m.x + m.y * m.y);
    *jac = r > 0.0f ? 1.0f / (2.0f * PI_F * PI_F * r) : 0.0f;
    float phi = atan2(m.y, m.x);
    phi = phi < 0.0f ? phi + 2.0f * PI_F : phi;
    return (float2)(phi * (0.5f * INV_PI_F), atan2(r, m.z) * INV_PI_F);
}

/* Texel (x, y) of the w x h map, wrapped as the layout's lookup wraps: lat-long repeats in
 * x (pbrt's in y too, Mitsuba's clamps y); the equal-area square mirrors across its edges'
 * midpoints. Returns the texel's index. */
ALWAYS_INLINE int env_texel(int layout, int w, int h, int x, int y)
{
    if (layout == ENV_LAYOUT_EQUAL_AREA) {
        if (x < 0 || x >= w) {
            x = x < 0 ? -x - 1 : 2 * w - 1 - x;
            y = h - 1 - y;
        }
        if (y < 0 || y >= h) {
            y = y < 0 ? -y - 1 : 2 * h - 1 - y;
            x = w - 1 - x;
        }
        return mni(mxi(y, 0), h - 1) * w + mni(mxi(x, 0), w - 1);
    }
    x = ((x % w) + w) % w;
    y = layout == ENV_LAYOUT_PBRT ? ((y % h) + h) % h : mni(mxi(y, 0), h - 1);
    return y * w + x;
}

ALWAYS_INLINE float3 env_rgb(__global const float *tex, int i)
{
    return (float3)(tex[3 * i], tex[3 * i + 1], tex[3 * i + 2]);
}

/* The map's bilinear lookup at (u, v), times its multiplier. */
ALWAYS_INLINE float3 env_texel_lookup(__global const float *env, float2 uv)
{
    int w = (int)env[9], h = (int)env[10], layout = (int)env[11];
    __global const float *tex = env + ENV_HEADER + (h + 1) + h * (w + 1);
    float fx = uv.x * (float)w - 0.5f;
    float fy = layout == ENV_LAYOUT_MITSUBA ? uv.y * (float)(h - 1) : uv.y * (float)h - 0.5f;
    float x0f = floor(fx), y0f = floor(fy);
    float tx = fx - x0f, ty = fy - y0f;
    int x0 = (int)x0f, y0 = (int)y0f;
    float3 top = (1.0f - tx) * env_rgb(tex, env_texel(layout, w, h, x0, y0)) +
                 tx * env_rgb(tex, env_texel(layout, w, h, x0 + 1, y0));
    float3 bot = (1.0f - tx) * env_rgb(tex, env_texel(layout, w, h, x0, y0 + 1)) +
                 tx * env_rgb(tex, env_texel(layout, w, h, x0 + 1, y0 + 1));
    return ((1.0f - ty) * top + ty * bot) * (float3)(env[12], env[13], env[14]);
}

/* Solid-angle pdf with which env_sample picks the direction at uv: p(u, v) jac, p piecewise
 * constant on the W x H cells. */
ALWAYS_INLINE float env_pdf(__global const float *env, float2 uv, float jac)
{
    int w = (int)env[9], h = (int)env[10];
    __global const float *marg = env + ENV_HEADER, *cond = marg + h + 1;
    int x = mni((int)(uv.x * (float)w), w - 1), y = mni((int)(uv.y * (float)h), h - 1);
    float p = (marg[y + 1] - marg[y]) * (float)h *
              (cond[y * (w + 1) + x + 1] - cond[y * (w + 1) + x]) * (float)w;
    return p * jac;
}

/* A direction towards the environment by its distribution, and its solid-angle pdf. */
ALWAYS_INLINE float3 env_sample(__global const float *env, float2 u, float *pdf)
{
    int w = (int)env[9], h = (int)env[10];
    __global const float *marg = env + ENV_HEADER, *cond = marg + h + 1;
    int y = sample_cdf(marg, h, u.y);
    __global const float *row = cond + y * (w + 1);
    int x = sample_cdf(row, w, u.x);
    float dy = (u.y - marg[y]) / mx(marg[y + 1] - marg[y], 1e-30f);
    float dx = (u.x - row[x]) / mx(row[x + 1] - row[x], 1e-30f);
    float2 uv = (float2)(((float)x + mn(dx, 1.0f)) / (float)w, ((float)y + mn(dy, 1.0f)) / (float)h);
    float p = (marg[y + 1] - marg[y]) * (float)h * (row[x + 1] - row[x]) * (float)w;
    float3 m;
    if ((int)env[11] == ENV_LAYOUT_EQUAL_AREA) { /* Clarberg's inverse */
        float a = 2.0f * uv.x - 1.0f, b = 2.0f * uv.y - 1.0f;
        float ap = absf(a), bp = absf(b);
        float sd = 1.0f - (ap + bp), r = 1.0f - absf(sd);
        float phi = (r == 0.0f ? 1.0f : (bp - ap) / r + 1.0f) * (0.25f * PI_F);
        float s = r * SQRT(mx(2.0f - r * r, 0.0f));
        float c = cos(phi), sn = sin(phi);
        m = (float3)(a < 0.0f ? -c * s : c * s, b < 0.0f ? -sn * s : sn * s,
                     sd < 0.0f ? -(1.0f - r * r) : 1.0f - r * r);
        *pdf = p * (0.25f * INV_PI_F);
    } else {
        float theta = PI_F * uv.y;
        float2 cs = cos_sin_2pi(uv.x);
        float st = sin(theta), ct = cos(theta);
        m = (float3)(st * cs.x, st * cs.y, ct);
        *pdf = st > 0.0f ? p / (2.0f * PI_F * PI_F * st) : 0.0f;
    }
    /* back to the world: the rotation's transpose */
    return (float3)(env[0] * m.x + env[3] * m.y + env[6] * m.z,
                    env[1] * m.x + env[4] * m.y + env[7] * m.z,
                    env[2] * m.x + env[5] * m.y + env[8] * m.z);
}
#endif

/* Samples a point on an emissive triangle chosen by power; false when the scene has no
 * usable light. light_rec: per light LIGHT_ROWS float4, (v0, pdf_area), (v1 - v0, twosided),
 * (v2 - v0, 0), (unit normal, 0), (L, 0) (clcache/render/lights.py: one record instead of nine
 * scattered vertex loads and the emitter's). */
ALWAYS_INLINE bool sample_light(__global const float4 *light_rec, __global const float *light_cdf,
                                int num_lights, __global const float *env, float u, float2 ut,
                                LightSample *ls)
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
    if (ls->infinite) { /* a direction (uniform, or by the map); p: the scene's centre
                         * (see disk_facing) */
        float pdf_dir;
#if LIGHT_ENVMAP
        ls->axis = env_sample(env, ut, &pdf_dir);
        float jac;
        ls->le += env_texel_lookup(env, env_uv(env, ls->axis, &jac));
#else
        ls->axis = sample_cone((float3)(0.0f, 0.0f, 1.0f), -1.0f, ut, &pdf_dir);
#endif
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
/* The environment's radiance towards unit d and the solid-angle pdf with which NEE picks d
 * (its record is the last: clcache/render/lights.py). */
ALWAYS_INLINE float3 environment(__global const float4 *light_rec, int num_lights,
                                 __global const float *env, float3 d, float *pdf)
{
    __global const float4 *r = light_rec + LIGHT_ROWS * (num_lights - 1);
#if LIGHT_ENVMAP
    float jac;
    float2 uv = env_uv(env, d, &jac);
    *pdf = r[0].w * env_pdf(env, uv, jac);
    return r[4].xyz + env_texel_lookup(env, uv);
#else
    *pdf = r[0].w * (0.25f * INV_PI_F);
    return r[4].xyz;
#endif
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

/* wavefront.cl - the wavefront path tracer launched by clcache/integrator.py.
 *
 * Stages per bounce: generate (once) -> extend (closest hit) -> shade (emission with MIS,
 * NEE with MIS, BSDF sampling, Russian roulette; pushes the next bounce and shadow rays onto
 * queues with atomic counters) -> shadow (any hit, adds the NEE contribution) -> ... ->
 * accumulate (per-pixel compensated sum of the wave's samples).
 *
 * Path state is structure-of-arrays, indexed by path id; queues hold path ids. Every path
 * owns its radiance slot L[pid] and at most one shadow ray per bounce, so no two work-items
 * ever write the same slot: no float atomics, and the image does not depend on queue order.
 * All paths in a bounce share its depth, passed as an argument. Depth counts scattering
 * events (pbrt's convention): at depth == max_depth a path only collects emission.
 *
 * With CACHE, the first diffuse hit at depth >= cutoff ends the path with the cache's
 * outgoing radiance (plus NEE in CACHE_INDIRECT mode); non-diffuse hits scatter on. */
#include "traverse.h"
#include "rng.h"
#include "bsdf.h"
#include "lights.h"
#if CACHE
#include "cache.h"
#endif

/* Russian roulette as pbrt does it: from depth RR_START_DEPTH a path survives with
 * probability min(1, max throughput component). A white furnace (beta stays 1) therefore runs
 * to max_depth and is exact; any absorbing path is cut short. */
#define RR_START_DEPTH 3

#if DEBUG_NAN
/* Debug builds (-DDEBUG_NAN=1): counters[2] keeps the smallest path id whose throughput,
 * radiance or NEE contribution is NaN or Inf in this bounce (x - x is 0 only when finite). */
#define CHECK_FINITE(v)                                                                  \
    if ((v).x - (v).x != 0.0f || (v).y - (v).y != 0.0f || (v).z - (v).z != 0.0f)        \
        atomic_min(&counters[2], pid);
#else
#define CHECK_FINITE(v)
#endif
#define SHADOW_EPSILON 1e-4f

__kernel void generate(int width, int height, int p0, int npix, int s0, int n, ulong seed,
                       float4 cam_x, float4 cam_y, float4 cam_z, float4 cam_p, float2 screen,
                       __global float4 *ray_o, __global float4 *ray_d, __global float4 *beta,
                       __global float4 *L, __global ulong *rng, __global int *queue)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    int pix = p0 + i % npix;
    int s = s0 + i / npix;
    ulong st = rng_seed(seed, (ulong)pix, (ulong)s);
    float2 j = rng_float2(&st);
    float px = (float)(pix % width) + j.x, py = (float)(pix / width) + j.y;
    float x = (2.0f * px / (float)width - 1.0f) * screen.x;
    float y = (1.0f - 2.0f * py / (float)height) * screen.y;
    float3 d = unit3(x * cam_x.xyz + y * cam_y.xyz + cam_z.xyz);
    ray_o[i] = (float4)(cam_p.xyz, 0.0f);
    ray_d[i] = (float4)(d, 0.0f);
    beta[i] = (float4)(1.0f, 1.0f, 1.0f, 0.0f); /* w: pdf of the last BSDF sample, 0 = no MIS */
    L[i] = (float4)(0.0f);
    rng[i] = st;
    queue[i] = i;
}

__kernel void extend(__global const int *queue, int n, __global const float4 *ray_o,
                     __global const float4 *ray_d, __global const float4 *nodes,
                     __global const float4 *tris, __global float4 *hit)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    int pid = queue[i];
    Ray r = make_ray(ray_o[pid].xyz, ray_d[pid].xyz);
    Hit h;
    h.t = INFINITY;
    h.slot = -1;
    trace_closest(nodes, tris, &r, &h);
    hit[pid] = (float4)(h.t, h.bary.x, h.bary.y, as_float(h.slot));
}

__kernel void shade(__global const int *queue, int n, int depth, int max_depth, float scene_eps,
                    __global const float4 *tris, __global const int2 *tri_info,
                    __global const float4 *materials, __global const float4 *emitters,
                    __global const int *light_slots, __global const float *light_cdf,
                    int num_lights, __global const float4 *hit, __global float4 *ray_o,
                    __global float4 *ray_d, __global float4 *beta, __global float4 *L,
                    __global ulong *rng, __global int *next_queue, __global int *counters,
                    __global float4 *shadow_o, __global float4 *shadow_d,
                    __global float4 *shadow_c
#if CACHE
                    , int cutoff, __global const uint *cache_start,
                    __global const uint *cache_count, __global const float4 *cache_pos,
                    __global const float4 *cache_flux, float4 cache_params, uint cache_buckets
#endif
                    )
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    int pid = queue[i];
    float4 h = hit[pid];
    int slot = as_int(h.w);
    if (slot < 0)
        return; /* escaped: the scenes have no environment light */
    float3 d = ray_d[pid].xyz;
    float3 wo = -d;
    float4 b4 = beta[pid];
    float3 b = b4.xyz;
    float3 v0 = tris[3 * slot].xyz, v1 = tris[3 * slot + 1].xyz, v2 = tris[3 * slot + 2].xyz;
    float3 p = (1.0f - h.y - h.z) * v0 + h.y * v1 + h.z * v2;
    float3 ng = cross3(v1 - v0, v2 - v0);
    float nlen = length3(ng);
    if (!(nlen > 0.0f))
        return; /* degenerate triangle: the watertight test cannot hit it, but be safe */
    ng /= nlen;
    int2 info = tri_info[slot];
    float4 acc = L[pid];

    if (info.y >= 0) {
        float3 le = emitted(emitters, info.y, ng, wo);
        float w = 1.0f;
        if (b4.w > 0.0f) {
            float cos_l = absf(dot3(ng, wo));
            /* edge-on (cos 0): the light could not have sampled this point, weight 1 */
            float pdf_light = cos_l > 0.0f ? emitters[2 * info.y + 1].x * h.x * h.x / cos_l
                                           : 0.0f;
            w = power_heuristic(b4.w, pdf_light);
        }
        acc.xyz += b * le * w;
    }
    if (depth >= max_depth) {
        L[pid] = acc;
        return;
    }
    ulong st = rng[pid];
    float3 ns = dot3(ng, wo) < 0.0f ? -ng : ng;
    float4 m = materials[info.x];
    int kind = (int)m.w;

#if CACHE
    bool at_cache = depth >= cutoff && bsdf_is_diffuse(kind);
    bool nee = !at_cache || CACHE_INDIRECT;
#else
    bool at_cache = false, nee = true;
#endif

    /* next-event estimation */
    float ul = rng_float(&st);
    float2 ut = rng_float2(&st);
    LightSample ls;
    if (nee &&
        sample_light(tris, tri_info, emitters, light_slots, light_cdf, num_lights, ul, ut, &ls)) {
        float3 to = ls.p - p;
        float d2 = dot3(to, to);
        float3 wi = to * (1.0f / SQRT(d2));
        float cos_l = -dot3(ls.n, wi);
        bool lit = d2 > 0.0f && (cos_l > 0.0f || ls.twosided);
        cos_l = absf(cos_l);
        float pdf_b;
        float3 f = bsdf_eval(kind, m, ns, wo, wi, &pdf_b);
        float pdf_l = ls.pdf_area * d2 / (cos_l > 0.0f ? cos_l : 1.0f);
        if (lit && cos_l > 0.0f && pdf_b > 0.0f && pdf_l > 0.0f) {
            /* no BSDF-sampled continuation at a cache vertex: NEE takes all the weight */
            float w = at_cache ? 1.0f : power_heuristic(pdf_l, pdf_b);
            float3 c = b * f * ls.le * (dot3(ns, wi) * w / pdf_l);
            CHECK_FINITE(c)
            if (max3(c) > 0.0f) {
                float3 o = offset_ray_origin(p, ns, scene_eps);
                float3 tgt = offset_ray_origin(ls.p, dot3(ls.n, wi) > 0.0f ? -ls.n : ls.n,
                                               scene_eps);
                int k = atomic_inc(&counters[1]);
                shadow_o[k] = (float4)(o, 1.0f - SHADOW_EPSILON);
                shadow_d[k] = (float4)(tgt - o, as_float(pid));
                shadow_c[k] = (float4)(c, 0.0f);
            }
        }
    }

#if CACHE
    if (at_cache) {
        Cache c = {cache_start, cache_count, cache_pos, cache_flux, cache_params, cache_buckets};
        acc.xyz += b * cache_radiance(&c, p, ns, m.xyz);
        L[pid] = acc;
        return;
    }
#endif

    /* BSDF sampling and Russian roulette */
    float2 ub = rng_float2(&st);
    float ur = rng_float(&st);
    float3 wi;
    float pdf;
    float3 wgt = bsdf_sample(kind, m, ns, wo, ub, &wi, &pdf);
    b *= wgt;
    float bmax = max3(b);
    if (depth + 1 >= RR_START_DEPTH) {
        float q = mn(1.0f, bmax);
        if (ur >= q)
            bmax = 0.0f;
        else
            b /= q;
    }
    CHECK_FINITE(acc)
    CHECK_FINITE(b)
    L[pid] = acc;
    rng[pid] = st;
    if (!(bmax > 0.0f))
        return;
    float3 side = dot3(ng, wi) < 0.0f ? -ng : ng;
    int k = atomic_inc(&counters[0]);
    next_queue[k] = pid;
    ray_o[pid] = (float4)(offset_ray_origin(p, side, scene_eps), 0.0f);
    ray_d[pid] = (float4)(wi, 0.0f);
    beta[pid] = (float4)(b, pdf);
}

__kernel void shadow(int n, __global const float4 *shadow_o, __global const float4 *shadow_d,
                     __global const float4 *shadow_c, __global const float4 *nodes,
                     __global const float4 *tris, __global float4 *L)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    float4 o = shadow_o[i], d = shadow_d[i];
    Ray r = make_ray(o.xyz, d.xyz);
    if (!trace_any(nodes, tris, &r, o.w))
        L[as_int(d.w)] += shadow_c[i];
}

/* Per pixel of the wave: Kahan-compensated sum of its ns samples, in sample order. The
 * correction is fed back into every addition, so it stays below an ulp of the sum (kept
 * apart, as in Neumaier's variant, it grew on long constant runs and lost digits); both words
 * go to the host (out[2i] = sum, out[2i+1] = low part), which adds them in float64: 1e5
 * samples of one pixel in one wave sum exactly. */
__kernel void accumulate(int npix, int ns, __global const float4 *L, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= npix)
        return;
    float4 sum = (float4)(0.0f), c = (float4)(0.0f);
    for (int s = 0; s < ns; ++s) {
        float4 y = L[s * npix + i] - c;
        float4 t = sum + y;
        c = (t - sum) - y;
        sum = t;
    }
    out[2 * i] = sum;
    out[2 * i + 1] = -c;
}

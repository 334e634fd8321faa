/* wavefront.cl - the wavefront path tracer launched by clcache/render/integrator.py.
 *
 * Stages per bounce: generate (once) -> extend (closest hit) -> shade (emission with MIS,
 * NEE with MIS, BSDF sampling, Russian roulette; pushes the next bounce and shadow rays onto
 * queues with atomic counters) -> shadow (any hit, adds the NEE contribution) -> ...; the
 * film's accumulate (cl/render/film.cl) then sums the wave's samples into pixels.
 *
 * Path state is structure-of-arrays, indexed by path id; queues hold path ids. Every path
 * owns its radiance slot L[pid] and at most one shadow ray per bounce, so no two work-items
 * ever write the same slot: no float atomics, and the image does not depend on queue order.
 * All paths in a bounce share its depth, passed as an argument. Depth counts scattering
 * events (pbrt's convention): at depth == max_depth a path only collects emission.
 *
 * A CACHE build of shade is the one the host launches at depths >= the cut-off (the plain
 * build runs below it, so those bounces cost exactly the path tracer's): a diffuse hit ends
 * the path with the cache's outgoing radiance (plus NEE in CACHE_INDIRECT mode); non-diffuse
 * hits scatter on. A CACHE_CAUSTIC build runs below the cut-off instead when a caustic cache
 * is given: every diffuse hit adds the caustic photons' radiance (light -> a chain of
 * bsdf_chains kinds -> here) and goes on; so that no light counts twice, what the path
 * finds through such a chain from that hit is left out: the emission it meets, and the NEE
 * of the chain's vertices (CAUSTIC_CHAIN, in every build of such a render: beta.w is the
 * negated pdf of a sample taken at a caustic hit, -inf along the chain after it; a
 * pass-through surface carries it unchanged, as photons cross it without a bounce). */
#include "accel/traverse.h"
#include "core/rng.h"
#include "render/surface.h"
#include "render/lights.h"
#include "render/filter.h"
#if CACHE
#include "cache/cache.h"
#endif

/* Russian roulette (-DRR_START_DEPTH, -DRR_MAX_SURVIVAL, -DRR_INV_THRESHOLD from
 * clcache/render/settings.py: Roulette): from RR_START_DEPTH scattering events on, a path
 * survives with probability min(RR_MAX_SURVIVAL, max component of beta x eta_scale /
 * threshold). eta_scale (ray_d.w) undoes the
 * (eta_i / eta_t)^2 that refraction divides radiance by, as pbrt-v4's etaScale and Mitsuba's
 * eta do: rolled on beta alone, a path inside glass (beta / 2.25) was rescaled to 1 there and
 * left with 2.25, so it reached a light carrying 2.25 x its emission. */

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
                       PATH_PARAMS, __global int *queue
#if FILTER_SPLAT
                       , __global float2 *jitter /* where in its pixel: film.cl splats from it */
#endif
                       )
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    int pix = p0 + i % npix;
    int s = s0 + i / npix;
    ulong st = rng_seed(seed, (ulong)pix, (ulong)s);
#if PIXEL_FILTER && !FILTER_SPLAT
    float weight;
    float2 f = filter_sample(&st, pix % width, pix / width, &weight);
    float px = f.x, py = f.y;
#else /* uniform in the pixel: the unit box, or a filter that accumulate splats */
    const float weight = 1.0f;
    float2 j = pixel_jitter(&st);
    float px = (float)(pix % width) + j.x, py = (float)(pix / width) + j.y;
#if FILTER_SPLAT
    jitter[i] = j;
#endif
#endif
    float x = (2.0f * px / (float)width - 1.0f) * screen.x;
    float y = (1.0f - 2.0f * py / (float)height) * screen.y;
    float3 d = unit3(x * cam_x.xyz + y * cam_y.xyz + cam_z.xyz);
#if THIN_LENS
    /* from a uniform point of the lens (radius cam_x.w) to where the pinhole ray meets the
     * plane in focus (cam_y.w along the view axis): that plane stays sharp */
    float2 l = cam_x.w * sample_disk_concentric(rng_float2(&st));
    float3 o = cam_p.xyz + l.x * cam_x.xyz + l.y * cam_y.xyz;
    d = unit3(cam_p.xyz + cam_y.w * (x * cam_x.xyz + y * cam_y.xyz + cam_z.xyz) - o);
    ray_o[i] = (float4)(o, 0.0f);
#else
    ray_o[i] = (float4)(cam_p.xyz, 0.0f);
#endif
    ray_d[i] = (float4)(d, 1.0f); /* w: the path's eta_scale */
    beta[i] = (float4)(1.0f, 1.0f, 1.0f, 0.0f); /* w: pdf of the last BSDF sample, 0 = no MIS */
    L[i] = (float4)(0.0f, 0.0f, 0.0f, weight); /* w: the filter's sample weight */
    rng[i] = st;
    queue[i] = i;
}

/* PREFETCH of two arrays' entries for the pair PREFETCH_AHEAD places after (i, j). */
ALWAYS_INLINE void prefetch_pair(__global const int *queue, int n, int i, int j,
                                 __global const float4 *a, __global const float4 *b)
{
    if (j + PREFETCH_AHEAD < n) {
        int q0 = queue[i + PREFETCH_AHEAD], q1 = queue[j + PREFETCH_AHEAD];
        PREFETCH(a + q0);
        PREFETCH(b + q0);
        PREFETCH(a + q1);
        PREFETCH(b + q1);
    }
}

/* Closest hits of paths pid[0..7] (the first `count` real, the rest repeating them) by
 * trace8: one packet where their rays are coherent, else (BVH_FLAT) every triangle. */
ALWAYS_INLINE void extend8(const int *pid, int count, __global const float4 *ray_o,
                           __global const float4 *ray_d, __global const float8 *nodes,
                           __global const float *tris, __global float4 *hit)
{
    Ray r[8];
    Hit h[8];
    for (int l = 0; l < 8; ++l) {
        r[l] = make_ray(ray_o[pid[l]].xyz, ray_d[pid[l]].xyz);
        h[l].t = INFINITY;
        h[l].slot = -1;
    }
    trace8(nodes, tris, r, h, count);
    for (int l = 0; l < count; ++l)
        hit[pid[l]] = (float4)(h[l].t, h[l].bary.x, h[l].bary.y, as_float(h[l].slot));
}

/* Closest hits of queued paths, two per work-item (entries i and i + (n + 1) / 2); in a
 * small scene (BVH_FLAT) eight, by flat_closest8, in the work-group's order of their
 * dominant axes (kz_sorted8). Host: Accel.work_items. */
__kernel FLAT_WG void extend(__global const int *queue, int n, __global const float4 *ray_o,
                             __global const float4 *ray_d, __global const float8 *nodes,
                             __global const float *tris, __global float4 *hit)
{
#if BVH_FLAT
    KZ_SORT_LOCALS
    int pid[8];
    int count = kz_sorted8(queue, n, ray_d, ids, kzs, sorted, pid);
    if (count > 0)
        extend8(pid, count, ray_o, ray_d, nodes, tris, hit);
#else
    int i, j;
    bool two;
    if (!ray_pair(n, &i, &j, &two))
        return;
    int p0 = queue[i], p1 = queue[j];
    prefetch_pair(queue, n, i, j, ray_o, ray_d);
    Ray r0 = make_ray(ray_o[p0].xyz, ray_d[p0].xyz), r1 = make_ray(ray_o[p1].xyz, ray_d[p1].xyz);
    Hit h0, h1;
    h0.t = h1.t = INFINITY;
    h0.slot = h1.slot = -1;
    trace_pair(nodes, tris, &r0, &h0, &r1, &h1, two, false);
    hit[p0] = (float4)(h0.t, h0.bary.x, h0.bary.y, as_float(h0.slot));
    if (two)
        hit[p1] = (float4)(h1.t, h1.bary.x, h1.bary.y, as_float(h1.slot));
#endif
}

/* extend for the camera's rays (depth 0): neighbouring queue entries are neighbouring
 * pixels, so entries 8i .. 8i + 7 are traced as one packet (trace8 in traverse.h, faster
 * than pairs for camera rays: docs/PERF.md: Traversal); a short last group repeats its last
 * entry. Host: ceil(n / 8) work-items. */
__kernel void extend_coherent(__global const int *queue, int n, __global const float4 *ray_o,
                              __global const float4 *ray_d, __global const float8 *nodes,
                              __global const float *tris, __global float4 *hit)
{
    int b = 8 * get_global_id(0);
    if (b >= n)
        return;
    int count = mni(8, n - b), pid[8];
    for (int l = 0; l < 8; ++l)
        pid[l] = queue[b + mni(l, count - 1)];
    extend8(pid, count, ray_o, ray_d, nodes, tris, hit);
}

#if MAT_MASK
/* After extend, where a scene has alpha masks (MAT_FLAG_MASKED): a queued path whose hit is
 * masked passes it with probability 1 - alpha (its own random numbers) and is traced on from
 * just beyond, as pbrt-v4's stochastic alpha test: no scattering event, no depth, the path's
 * direction and MIS unchanged (ray_o.w takes the distance passed, as for pass-through
 * surfaces). At most MASK_PASSES masked surfaces a bounce (foliage is rarely deeper); one
 * path a work-item. */
#define MASK_PASSES 64
__kernel void skip_masked(__global const int *queue, int n, float scene_eps, SCENE_PARAMS,
                          __global const float8 *nodes, __global float4 *ray_o,
                          __global const float4 *ray_d, __global float4 *hit,
                          __global ulong *rng)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    int pid = queue[i];
    SceneData sd = {SCENE_NAMES};
    float4 h = hit[pid];
    int slot = as_int(h.w);
    if (slot < 0)
        return;
    int kind, flags;
    material_kind(materials, tri_info[slot].x, &kind, &flags);
    if (!(flags & MAT_FLAG_MASKED))
        return;
    ulong st = rng[pid];
    float4 o = ray_o[pid];
    float3 d = ray_d[pid].xyz;
    for (int k = 0; k < MASK_PASSES; ++k) {
        Surface sf;
        float3 e1, e2;
        if (!surface_geometry(&sd, slot, h.yz, &sf, &e1, &e2))
            break;
        surface_material(&sd, slot, h.yz, &sf, e1, e2);
        float a = material_alpha(materials, tri_info[slot].x, sf.uv, tex_records, texels);
        if (rng_float(&st) < a)
            break; /* the surface is there: shade it */
        o = (float4)(offset_ray_origin(sf.p, dot3(sf.ng, d) < 0.0f ? -sf.ng : sf.ng, scene_eps),
                     o.w + h.x);
        Ray r[8];
        Hit hh[8];
        for (int l = 0; l < 8; ++l) {
            r[l] = make_ray(o.xyz, d);
            hh[l].t = INFINITY;
            hh[l].slot = -1;
        }
        trace8(nodes, tris, r, hh, 1);
        h = (float4)(hh[0].t, hh[0].bary.x, hh[0].bary.y, as_float(hh[0].slot));
        slot = hh[0].slot;
        if (slot < 0)
            break;
        material_kind(materials, tri_info[slot].x, &kind, &flags);
        if (!(flags & MAT_FLAG_MASKED))
            break;
    }
    hit[pid] = h;
    ray_o[pid] = o;
    rng[pid] = st;
}
#endif

#if CACHE
/* The cache's radiance leaving a diffuse hit toward wo. Its plane test works on geometric
 * normals turned to the viewer; a one-sided material seen from behind reflects nothing. */
ALWAYS_INLINE float3 cache_vertex(const Cache *c, const Surface *sf, float3 wo)
{
    if ((sf->m.flags & MAT_FLAG_TWOSIDED) == 0 && dot3(wo, sf->ns) <= 0.0f)
        return (float3)(0.0f);
    float3 nv = dot3(sf->ng, wo) < 0.0f ? -sf->ng : sf->ng;
    return cache_radiance(c, sf->p, nv, bsdf_diffuse_reflectance(sf->m));
}
#endif

/* One path's vertex: emission, NEE, cache, BSDF sample, roulette. Writes the path's own
 * slots (L, rng, ray, beta, and its shadow ray at index pid); returns bit 1 if the path
 * continues and bit 2 if it cast a shadow ray (the kernel below queues it). */
ALWAYS_INLINE int shade_path(int pid, int depth, int max_depth, float scene_eps,
                    const SceneData *sd, __global const float4 *emitters, LIGHTS_PARAMS,
                    __global const float4 *hit, PATH_PARAMS, __global int *counters,
                    SHADOW_PARAMS
#if CACHE
                    , const Cache *cache
#endif
                    )
{
    float4 h = hit[pid];
    int slot = as_int(h.w);
    int out = 0;
    if (slot < 0) {
#if LIGHT_INFINITE
        /* escaped: the environment's radiance, MIS-weighted against its NEE (beta.w: the
         * last BSDF sample's pdf, 0 for a camera ray) */
        float pdf_l;
        float3 le = environment(light_rec, num_lights, env, ray_d[pid].xyz, &pdf_l);
        float4 b4 = beta[pid], acc = L[pid];
#if CAUSTIC_CHAIN
        if (b4.w == -INFINITY) /* through a delta chain from a caustic hit: the cache's */
            return 0;
        b4.w = absf(b4.w);
#endif
        acc.xyz += b4.xyz * le * (b4.w > 0.0f ? power_heuristic_ratio(pdf_l / b4.w) : 1.0f);
        L[pid] = acc;
#endif
        return 0; /* escaped */
    }
    __global const int2 *tri_info = sd->tri_info;
    int emitter = tri_info[slot].y;
    float4 d4 = ray_d[pid];
    /* a last vertex only collects emission: at max_depth, and after a cache vertex of the
     * indirect mode, whose BSDF-sampled ray (marked by a negative eta_scale) looks only for
     * the direct light that its NEE shares by MIS */
    bool last = depth >= max_depth || d4.w < 0.0f;
    if (last && emitter < 0)
        return 0; /* no surface to compute */
    Surface sf;
    float3 e1, e2;
    if (!surface_geometry(sd, slot, h.yz, &sf, &e1, &e2))
        return 0; /* degenerate triangle: the watertight test cannot hit it, but be safe */
    float3 wo = -d4.xyz;
    float eta_scale = d4.w;
    float4 b4 = beta[pid];
    float3 b = b4.xyz;
    float3 p = sf.p, ng = sf.ng;
#if CAUSTIC_CHAIN
    bool in_chain = b4.w == -INFINITY; /* its emission is the caustic cache's */
    float pdf_prev = b4.w; /* (negative: sampled at a caustic hit) */
    b4.w = in_chain ? 0.0f : absf(b4.w);
    if (in_chain)
        emitter = -1;
#endif
#if CACHE
    cache_prefetch(cache, p);
#endif
    float4 acc = L[pid];

#if MAT_PASS_THROUGH
    /* the distance from the vertex whose BSDF sample b4.w is to this ray's origin: the
     * surfaces passed straight through since (their shadow rays go on through them too) */
    float t_mis = ray_o[pid].w + h.x;
#else
    float t_mis = h.x;
#endif
    if (emitter >= 0) {
        float3 le = emitted(emitters, emitter, ng, wo);
        float w = 1.0f;
        if (b4.w > 0.0f) {
            float cos_l = absf(dot3(ng, wo));
            /* the light's solid-angle pdf pdf_area t^2 / cos over the BSDF's (b4.w); edge-on
             * (cos 0) the light could not have sampled this point: weight 1 */
            float r = cos_l > 0.0f ? emitters[EMITTER_ROWS * emitter + 1].x * t_mis * t_mis /
                                         (cos_l * b4.w)
                                   : 0.0f;
            w = power_heuristic_ratio(r);
        }
        acc.xyz += b * le * w;
    }
    if (last) {
        L[pid] = acc;
        return 0;
    }
    float3 dpdu = surface_material(sd, slot, h.yz, &sf, e1, e2);
#if CACHE && CACHE_CAUSTIC
    bool caustic_here = bsdf_is_diffuse(sf.m.kind);
    if (caustic_here) /* the caustic photons' light; the path goes on */
        acc.xyz += b * cache_vertex(cache, &sf, wo);
    bool at_cache = false;
#elif CACHE
    bool at_cache = bsdf_is_diffuse(sf.m.kind);
#if !CACHE_INDIRECT
    if (at_cache) { /* the path ends here, with no NEE: no frame, no random numbers */
        acc.xyz += b * cache_vertex(cache, &sf, wo);
        L[pid] = acc;
        return 0;
    }
#endif
#else
    bool at_cache = false;
#endif
    sf.frame = surface_frame(sf.ns, dpdu);
    ulong st = rng[pid];
    Material m = sf.m;
    float3 wo_l = frame_to_local(sf.frame, wo);
    bool nee = !bsdf_is_delta(m);
#if CAUSTIC_CHAIN
    /* a chain vertex after a caustic hit: light it sends there is the caustic photons' */
    bool chain_vertex = pdf_prev < 0.0f && bsdf_chains(m.kind);
#if CAUSTIC_GLOSSY
    nee = nee && !chain_vertex; /* (a delta-only chain's vertices have no NEE) */
#endif
#endif

    /* next-event estimation */
    float ul = rng_float(&st);
    float2 ut = rng_float2(&st);
    LightSample ls;
    if (nee &&
        sample_light(light_rec, light_cdf, num_lights, env, ul, ut, &ls)) {
        float3 to = ls.p - p;
#if LIGHT_DISTANT || LIGHT_INFINITE
        if (ls.distant || ls.infinite) { /* the shadow ray leaves the scene's bounding sphere */
            to = (2.0f * ls.cone.x) * ls.axis;
            ls.p = p + to;
        }
#endif
        float d2 = dot3(to, to);
        float3 wi = to * (1.0f / SQRT(d2 > 0.0f ? d2 : 1.0f));
#if LIGHT_DELTA
        if (ls.point || ls.distant || ls.infinite) /* facing the receiver: cos_l is 1 */
            ls.n = -wi;
#endif
#if LIGHT_POINTS
        if (ls.point)
            ls.le *= spot_falloff(&ls, -wi);
#endif
        float cos_l = -dot3(ls.n, wi);
        bool lit = d2 > 0.0f && (cos_l > 0.0f || ls.twosided);
        cos_l = absf(cos_l);
        float pdf_b;
        float3 wi_l = frame_to_local(sf.frame, wi);
        float3 f = bsdf_eval(m, wo_l, wi_l, &pdf_b);
        float a = ls.pdf_area * d2; /* the light's solid-angle pdf is a / cos_l */
#if LIGHT_DISTANT || LIGHT_INFINITE
        /* no falloff with distance: irradiance; the environment's pdf is per solid angle */
        a = ls.distant || ls.infinite ? ls.pdf_area : a;
#endif
        if (lit && cos_l > 0.0f && pdf_b > 0.0f && a > 0.0f) {
            /* weight / pdf = 1 / (pdf (1 + r^2)) with r = pdf_b / pdf, the power heuristic
             * folded into one division (two in all here, from four); a cache vertex of the
             * indirect mode shares it with its emission-only BSDF ray (below) */
            float r = pdf_b * cos_l / a;
#if LIGHT_DELTA
            r = ls.point || ls.distant ? 0.0f : r; /* no BSDF sample finds them: NEE alone */
#endif
            float3 c = b * f * ls.le * (absf(wi_l.z) * cos_l / (a * (1.0f + r * r)));
            CHECK_FINITE(c)
            if (max3(c) > 0.0f) {
                float3 o = offset_ray_origin(p, dot3(ng, wi) < 0.0f ? -ng : ng, scene_eps);
                float3 tgt = offset_ray_origin(ls.p, dot3(ls.n, wi) > 0.0f ? -ls.n : ls.n,
                                               scene_eps);
                shadow_o[pid] = (float4)(o, 1.0f - SHADOW_EPSILON);
#if MAT_PASS_THROUGH
                /* w: the surfaces it may pass straight through, as many as the BSDF's path
                 * to the light could (each a scattering event); none from a cache vertex,
                 * whose BSDF ray stops at the first surface */
                shadow_d[pid] = (float4)(tgt - o, at_cache ? 0.0f : (float)(max_depth - depth - 1));
#else
                shadow_d[pid] = (float4)(tgt - o, 0.0f);
#endif
                shadow_c[pid] = (float4)(c, 0.0f);
                out |= 2;
            }
        }
    }

#if CACHE_INDIRECT
    if (at_cache) /* after NEE: the cache's bounced light; the BSDF ray below ends the path */
        acc.xyz += b * cache_vertex(cache, &sf, wo);
#endif

    /* BSDF sampling and Russian roulette */
    float3 ub = (float3)(rng_float2(&st), rng_float(&st));
    float ur = rng_float(&st);
    float3 wi_l;
    float pdf;
    int flags;
    float3 wgt = bsdf_sample(m, wo_l, ub, &wi_l, &pdf, &flags, BSDF_RADIANCE);
    float3 wi = frame_to_world(sf.frame, wi_l);
    b *= wgt;
    eta_scale *= bsdf_eta2(m, wo_l, flags);
    float bmax = flags ? max3(b) : 0.0f;
    if (depth + 1 >= RR_START_DEPTH) {
        float q = mn(RR_MAX_SURVIVAL, bmax * eta_scale * RR_INV_THRESHOLD);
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
        return out;
    float3 side = dot3(ng, wi) < 0.0f ? -ng : ng;
    float t0 = 0.0f;
    bool passed = false;
#if MAT_PASS_THROUGH
    if (flags & BSDF_STRAIGHT) {
        /* straight through: the MIS of the vertex before it carries on (pdf and distance),
         * as its NEE's shadow ray passes here too */
        pdf = b4.w;
        t0 = t_mis;
        passed = true;
    }
#endif
#if CAUSTIC_CHAIN
    if (passed)
        pdf = pdf_prev; /* (the chain's mark, or the caustic hit's, passes too) */
#if CACHE && CACHE_CAUSTIC
    else if (caustic_here)
        pdf = -pdf; /* sampled at a caustic hit */
#endif
    else if (chain_vertex && (flags & CAUSTIC_LOBES))
        pdf = -INFINITY; /* the chain from a caustic hit goes on */
#else
    (void)passed;
#endif
    ray_o[pid] = (float4)(offset_ray_origin(p, side, scene_eps), t0);
    /* NEE alone at a cache vertex (all the MIS weight on the light) gave pixels six times a
       light's radiance on surfaces beside it (its 1/d^2): the emission-only ray takes the
       BSDF's share */
    ray_d[pid] = (float4)(wi, at_cache ? -eta_scale : eta_scale);
    beta[pid] = (float4)(b, pdf);
    return out | 1;
}

/* The shade stage: shade_path for every queued path, then both queues filled with one
 * global atomic per work-group (a contended global atomic per path would dominate the stage
 * on PoCL), at offsets from one work-item's scan of the group's flags (cheaper than two local
 * atomics per path; docs/PERF.md: Render). Paths keep work-item order within a group. The
 * barriers need every work-item, so none returns early here. */
__kernel __attribute__((reqd_work_group_size(WG_SIZE, 1, 1)))
void shade(__global const int *queue, int n, int depth, int max_depth, float scene_eps,
                    SCENE_PARAMS, __global const float4 *emitters, LIGHTS_PARAMS,
                    __global const float4 *hit, PATH_PARAMS, __global int *next_queue,
                    __global int *counters, SHADOW_PARAMS, __global int *shadow_queue
#if CACHE
                    , CACHE_PARAMS
#endif
                    )
{
    __local int wg_out[WG_SIZE], wg_base[2];
    int i = get_global_id(0);
    int pid = i < n ? queue[i] : -1;
    if (i + PREFETCH_AHEAD < n) { /* the state shade_path reads */
        int q = queue[i + PREFETCH_AHEAD];
        PREFETCH(hit + q);
        PREFETCH(ray_d + q);
        PREFETCH(beta + q);
        PREFETCH(L + q);
#if !CACHE || CACHE_INDIRECT
        PREFETCH(rng + q); /* a path ending at the cache draws no random number */
#endif
    }
    SceneData sd = {SCENE_NAMES};
#if CACHE
    Cache cache = {CACHE_NAMES};
#endif
    int out = pid < 0 ? 0 : shade_path(pid, depth, max_depth, scene_eps, &sd, emitters,
                                       LIGHTS_NAMES, hit, PATH_NAMES, counters, SHADOW_NAMES
#if CACHE
                                       , &cache
#endif
                                       );
    int lid = get_local_id(0);
    wg_out[lid] = out;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (lid == 0) { /* exclusive scans of both flags, in work-item order */
        int c0 = 0, c1 = 0;
        for (int k = 0; k < WG_SIZE; ++k) {
            int o = wg_out[k];
            wg_out[k] = c0 | (c1 << 16);
            c0 += o & 1;
            c1 += (o >> 1) & 1;
        }
        wg_base[0] = atomic_add(&counters[0], c0);
        wg_base[1] = atomic_add(&counters[1], c1);
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    int ofs = wg_out[lid];
    if (out & 1)
        next_queue[wg_base[0] + (ofs & 0xFFFF)] = pid;
    if (out & 2)
        shadow_queue[wg_base[1] + (ofs >> 16)] = pid;
}

#if MAT_PASS_THROUGH
/* Shadow rays in a scene whose surfaces may let light straight through (bsdf_passes): each
 * goes from hit to hit (closest hits, trace8 on this work-item's rays) and carries the
 * product of what the surfaces it meets let through, up to shadow_d.w of them (the BSDF's
 * path could pass no more within the depth); any other surface blocks it. Exact, no
 * sampling: the same transmittance the BSDF's pass-through lobe has in expectation. */
ALWAYS_INLINE void shadow_through(const int *pid, int count, SHADOW_PARAMS,
                                  __global const float8 *nodes, const SceneData *sd,
                                  float scene_eps, __global float4 *L)
{
    float3 o[8], tgt[8], tr[8];
    int left[8];
    bool live[8];
    for (int l = 0; l < count; ++l) {
        float4 o4 = shadow_o[pid[l]], d4 = shadow_d[pid[l]];
        o[l] = o4.xyz;
        tgt[l] = o4.xyz + d4.xyz;
        left[l] = (int)d4.w;
        tr[l] = (float3)(1.0f);
        live[l] = true;
    }
    for (;;) {
        int lane[8], m = 0;
        for (int l = 0; l < count; ++l)
            if (live[l])
                lane[m++] = l;
        if (m == 0)
            return;
        Ray r[8];
        Hit h[8];
        for (int k = 0; k < 8; ++k) {
            int l = lane[mni(k, m - 1)];
            r[k] = make_ray(o[l], tgt[l] - o[l]);
            h[k].t = 1.0f - SHADOW_EPSILON;
            h[k].slot = -1;
        }
        trace8(nodes, sd->tris, r, h, m);
        for (int k = 0; k < m; ++k) {
            int l = lane[k];
            if (h[k].slot < 0) { /* reached the light */
                L[pid[l]].xyz += tr[l] * shadow_c[pid[l]].xyz;
                live[l] = false;
                continue;
            }
            int kind, flags, mid = sd->tri_info[h[k].slot].x;
            material_kind(sd->materials, mid, &kind, &flags);
            bool mask = false;
#if MAT_MASK
            mask = (flags & MAT_FLAG_MASKED) != 0;
#endif
            Surface sf;
            float3 e1, e2;
            if (!(mask || bsdf_passes(kind)) || (!mask && left[l]-- <= 0) ||
                !surface_geometry(sd, h[k].slot, h[k].bary, &sf, &e1, &e2)) {
                live[l] = false;
                continue;
            }
            surface_material(sd, h[k].slot, h[k].bary, &sf, e1, e2);
#if MAT_MASK
            if (mask) { /* through the holes, or through the surface if it passes light (its
                         * pass-through taken as the mask's, free of the depth: an
                         * approximation where the depth binds) */
                float a = material_alpha(sd->materials, mid, sf.uv, sd->tex_records, sd->texels);
                tr[l] *= (1.0f - a) + (bsdf_passes(kind) ? a * bsdf_pass_through(sf.m) : 0.0f);
            } else
#endif
            tr[l] *= bsdf_pass_through(sf.m);
            float3 d = tgt[l] - o[l];
            o[l] = offset_ray_origin(sf.p, dot3(sf.ng, d) < 0.0f ? -sf.ng : sf.ng, scene_eps);
            live[l] = max3(tr[l]) > 0.0f;
        }
    }
}

/* Shadow rays of queued paths, two per work-item as in extend (eight in a small scene). */
__kernel FLAT_WG void shadow(__global const int *shadow_queue, int n, SHADOW_PARAMS,
                             __global const float8 *nodes, __global float4 *L,
                             float scene_eps, SCENE_PARAMS)
{
    SceneData sd = {SCENE_NAMES};
    int pid[8], count = 0;
#if BVH_FLAT
    for (int b = 8 * get_global_id(0); count < 8 && b + count < n; ++count)
        pid[count] = shadow_queue[b + count];
#else
    int i, j;
    bool two;
    if (ray_pair(n, &i, &j, &two)) {
        pid[count++] = shadow_queue[i];
        if (two)
            pid[count++] = shadow_queue[j];
    }
#endif
    if (count > 0)
        shadow_through(pid, count, SHADOW_NAMES, nodes, &sd, scene_eps, L);
}
#else
/* Shadow rays of queued paths, two per work-item as in extend; in a small scene (BVH_FLAT)
 * eight, by occluded8, in the work-group's order of their dominant axes. */
__kernel FLAT_WG void shadow(__global const int *shadow_queue, int n, SHADOW_PARAMS,
                             __global const float8 *nodes, __global const float *tris,
                             __global float4 *L)
{
#if BVH_FLAT
    KZ_SORT_LOCALS
    int pid[8];
    Ray r[8];
    Hit h[8];
    int count = sorted_rays8(shadow_queue, n, shadow_o, shadow_d, ids, kzs, sorted, pid, r, h);
    if (count == 0)
        return;
    int occ = occluded8(nodes, tris, r, h, count);
    for (int l = 0; l < count; ++l)
        if (!((occ >> l) & 1))
            L[pid[l]] += shadow_c[pid[l]];
#else
    int i, j;
    bool two;
    if (!ray_pair(n, &i, &j, &two))
        return;
    int p0 = shadow_queue[i], p1 = shadow_queue[j];
    prefetch_pair(shadow_queue, n, i, j, shadow_o, shadow_d);
    float4 o0 = shadow_o[p0], o1 = shadow_o[p1];
    Ray r0 = make_ray(o0.xyz, shadow_d[p0].xyz), r1 = make_ray(o1.xyz, shadow_d[p1].xyz);
    Hit h0, h1;
    h0.t = o0.w;
    h1.t = o1.w;
    int occ = trace_pair(nodes, tris, &r0, &h0, &r1, &h1, two, true);
    if (!(occ & 1))
        L[p0] += shadow_c[p0];
    if (two && !(occ & 2))
        L[p1] += shadow_c[p1];
#endif
}
#endif

/* photons.cl - the photon pass of the ambient light cache (host:
 * clcache/cache/photon_cache.py).
 *
 * Photon path i is emitted from a light chosen by power, at a uniform point, in a cosine
 * direction (either side, for two-sided lights), carrying flux Phi = Le * pi * sides / pdf_area
 * (sum over photons / N estimates the lights' power). It is traced through the BVH for up to
 * PHOTON_DEPTH surface hits with Russian roulette. Each diffuse hit k may store a photon in the
 * fixed slot i * PHOTON_DEPTH + k (the incident flux, the normal turned towards the arriving
 * photon); unused slots keep the key GRID_EMPTY. Fixed slots make
 * the stored set and its order independent of scheduling, so the cache is deterministic.
 * CACHE_STORE_FIRST (cache mode "full") also stores the first hit from the light.
 * CACHE_CAUSTIC (the caustic cache): a path lives only while it bounces off kinds that
 * bsdf_chains (mirror, dielectrics, conductors; a pass-through surface it crosses is no
 * bounce), and stores at the diffuse hit after at least one such bounce: the caustic photons
 * (light -> specular or glossy+ -> diffuse). Only
 * a direction that meets the specular surfaces' bounding sphere (aim: centre, radius) can
 * begin one, so an area or point light's photons leave uniformly within the cone that sphere
 * subtends (flux Le cos / (pdf_area pdf_cone)); a light inside it, and the distant and
 * environment lights, emit as for the main cache. */
#include "accel/traverse.h"
#include "core/rng.h"
#include "render/surface.h"
#include "render/lights.h"
#include "cache/hashgrid.h"

#define PHOTON_STREAM 0x9E3779B97F4A7C15UL /* keeps photon and camera RNG streams apart */

/* One photon path's state between bounces. */
typedef struct {
    ulong st;
    float3 o, d, flux;
    int i;        /* the path's index: its slots are i * depth .. i * depth + depth - 1 */
    uint stored;
    int chain;    /* CACHE_CAUSTIC: the caustic chain's bounces so far */
    bool live;
} PhotonPath;

/* Emission of path i: a light by power, a uniform point, a cosine direction. */
ALWAYS_INLINE void photon_emit(PhotonPath *p, int i, int depth, ulong seed, float scene_eps,
                               __global const float4 *light_rec,
                               __global const float *light_cdf, int num_lights,
                               __global const float *env, __global uint *ph_key, float4 aim)
{
    p->i = i;
    p->stored = 0;
    p->chain = 0;
    p->live = false;
    for (int k = 0; k < depth; ++k)
        ph_key[i * depth + k] = GRID_EMPTY;
    ulong st = rng_seed(seed, PHOTON_STREAM, (ulong)i);
    float ul = rng_float(&st);
    float2 ut = rng_float2(&st);
    LightSample ls;
    if (!sample_light(light_rec, light_cdf, num_lights, env, ul, ut, &ls))
        return;
#if CACHE_CAUSTIC
    float3 to_aim = aim.xyz - ls.p;
    float d2 = dot3(to_aim, to_aim);
    bool aimed = aim.w > 0.0f && d2 > aim.w * aim.w;
#if LIGHT_DELTA
    aimed = aimed && !ls.distant && !ls.infinite;
#endif
    if (aimed) { /* uniform in the cone of the specular surfaces' bounding sphere */
        float pdf_dir, cos_max = SQRT(mx(0.0f, 1.0f - aim.w * aim.w / d2));
        p->d = sample_cone(to_aim * (1.0f / SQRT(d2)), cos_max, rng_float2(&st), &pdf_dir);
        float f = 0.0f;
#if LIGHT_POINTS
        if (ls.point) {
            f = spot_falloff(&ls, p->d);
            p->o = ls.p;
        } else
#endif
        {
            float c = dot3(ls.n, p->d);
            f = ls.twosided ? absf(c) : mx(c, 0.0f);
            p->o = offset_ray_origin(ls.p, c < 0.0f ? -ls.n : ls.n, scene_eps);
        }
        p->flux = ls.le * (f / (ls.pdf_area * pdf_dir));
        p->st = st;
        p->live = f > 0.0f;
        return;
    }
#endif
#if LIGHT_POINTS
    if (ls.point) { /* uniform in a spot's cone (a point light's sphere), flux I f / pdfs */
        float pdf_dir;
        bool spot = ls.cone.z != 0.0f;
        p->d = sample_cone(spot ? ls.axis : (float3)(0.0f, 0.0f, 1.0f),
                           spot ? ls.cone.x : -1.0f, rng_float2(&st), &pdf_dir);
        p->flux = ls.le * (spot_falloff(&ls, p->d) / (ls.pdf_area * pdf_dir));
        p->o = ls.p;
        p->st = st;
        p->live = true;
        return;
    }
#endif
#if LIGHT_INFINITE
    if (ls.infinite) { /* through the disk of the bounding sphere facing its direction */
        ls.p = disk_facing(ls.p, ls.axis, ls.cone.x, rng_float2(&st));
        ls.distant = true; /* from here on, the same as a distant light's */
    }
#endif
#if LIGHT_DISTANT || LIGHT_INFINITE
    if (ls.distant) { /* from the disk facing the light, its pdf 1 / (pi R^2) */
        p->d = -ls.axis;
        p->flux = ls.le * (PI_F * ls.cone.x * ls.cone.x / ls.pdf_area);
        p->o = ls.p;
        p->st = st;
        p->live = true;
        return;
    }
#endif
    float sides = ls.twosided ? 2.0f : 1.0f;
    float3 nl = (ls.twosided && rng_float(&st) < 0.5f) ? -ls.n : ls.n;
    float pdf_dir;
    p->d = sample_cosine_hemisphere(nl, rng_float2(&st), &pdf_dir);
    p->flux = ls.le * (PI_F * sides / ls.pdf_area);
    p->o = offset_ray_origin(ls.p, nl, scene_eps);
    p->st = st;
    p->live = true;
}

/* Surface hit k of a live path (h->slot < 0: it escaped): store, scatter, roulette. The last
 * hit scatters nothing, so it needs only the geometry and the material's kind (the shading
 * frame and textures skipped there). */
ALWAYS_INLINE void photon_bounce(PhotonPath *p, int k, int depth, const Hit *h,
                                 float scene_eps, const SceneData *sd,
                                 __global float4 *ph_pos, __global float4 *ph_flux,
                                 __global uint *ph_key)
{
    Surface sf;
    float3 e1, e2;
    if (h->slot < 0 || !surface_geometry(sd, h->slot, h->bary, &sf, &e1, &e2)) {
        p->live = false;
        return;
    }
#if MAT_MASK
    { /* an alpha mask's hole: on straight, unstored (a photon step spent, unlike a camera
       * path's, which passes for free: photon paths are rarely that deep) */
        int mk, mf, mid = sd->tri_info[h->slot].x;
        material_kind(sd->materials, mid, &mk, &mf);
        if (mf & MAT_FLAG_MASKED) {
            surface_material(sd, h->slot, h->bary, &sf, e1, e2);
            float a = material_alpha(sd->materials, mid, sf.uv, sd->tex_records, sd->texels);
            if (!(rng_float(&p->st) < a)) {
                p->o = offset_ray_origin(sf.p, dot3(sf.ng, p->d) < 0.0f ? -sf.ng : sf.ng,
                                         scene_eps);
                return;
            }
        }
    }
#endif
    bool last = k + 1 >= depth;
    int kind, mflags;
    if (last) {
        material_kind(sd->materials, sd->tri_info[h->slot].x, &kind, &mflags);
    } else {
        float3 dpdu = surface_material(sd, h->slot, h->bary, &sf, e1, e2);
        sf.frame = surface_frame(sf.ns, dpdu);
        kind = sf.m.kind;
        mflags = sf.m.flags;
    }
    float3 pt = sf.p, ng = sf.ng;
    float3 wo = -p->d;
    float3 ns = dot3(ng, wo) < 0.0f ? -ng : ng; /* geometric, towards the arriving photon */
#if CACHE_CAUSTIC
    bool store = bsdf_is_diffuse(kind) && p->chain > 0;
#elif CACHE_STORE_FIRST
    bool store = bsdf_is_diffuse(kind);
#else
    bool store = bsdf_is_diffuse(kind) && k > 0;
#endif
    /* a one-sided material lit from behind reflects nothing: no photon (bsdf_sample below
     * then fails and ends the path) */
    if ((mflags & MAT_FLAG_TWOSIDED) == 0 && dot3(wo, sf.ns) <= 0.0f &&
        kind != MAT_KIND_DIELECTRIC)
        store = false;
    if (store) {
        int s = p->i * depth + k;
        ph_pos[s] = (float4)(pt, as_float(oct_encode(ns)));
        ph_flux[s] = (float4)(p->flux, 0.0f);
        ph_key[s] = 0u; /* bucket assigned once the grid size is known */
        ++p->stored;
    }
    if (last) { /* a scattered direction would never be traced */
        p->live = false;
        return;
    }
    float pdf;
    int flags;
    float3 wi_l;
    float3 u3 = (float3)(rng_float2(&p->st), rng_float(&p->st));
    float3 wgt = bsdf_sample(sf.m, frame_to_local(sf.frame, wo), u3, &wi_l, &pdf, &flags,
                             BSDF_IMPORTANCE);
    float3 wi = frame_to_world(sf.frame, wi_l);
    float q = mn(0.95f, max3(wgt));
#if CACHE_CAUSTIC
    {
        bool through = (flags & BSDF_STRAIGHT) != 0; /* (no bounce) */
        if (!through && !(bsdf_chains(kind) && (flags & CAUSTIC_LOBES)))
            flags = 0; /* no longer a caustic path */
        else if (!through)
            ++p->chain;
    }
#endif
    if (!flags || !(rng_float(&p->st) < q)) {
        p->live = false;
        return;
    }
    p->flux *= wgt / q;
    p->o = offset_ray_origin(pt, dot3(ng, wi) < 0.0f ? -ng : ng, scene_eps);
    p->d = wi;
}

#if BVH_FLAT
#define PHOTON_LANES 8 /* eight paths' rays against every triangle (flat_closest8) */
#else
#define PHOTON_LANES 2 /* two paths' traversals interleaved (trace_pair) */
#endif

/* This work-item's paths: eight in a row in a small mesh (BVH_FLAT), else i and
 * i + (n + 1) / 2 (ray_pair); -1 for none. */
ALWAYS_INLINE void photon_paths(int n, int *idx)
{
#if BVH_FLAT
    int b = PHOTON_LANES * get_global_id(0);
    for (int l = 0; l < PHOTON_LANES; ++l)
        idx[l] = b + l < n ? b + l : -1;
#else
    bool two;
    bool any = ray_pair(n, &idx[0], &idx[1], &two);
    idx[0] = any ? idx[0] : -1;
    idx[1] = any && two ? idx[1] : -1;
#endif
}

#if BVH_FLAT
/* The next hits of the work-group's live paths, eight rays at a time in the order of their
 * dominant axes (kz_sort), as the renderer's extend takes them, so that most eight share
 * one packet's permutation: the rays and hits pass through local memory (ro, rd, rh, one
 * entry per path of the group; with the sort's arrays 27 KB at WG_SIZE 64, within the 32 KB
 * every OpenCL device has). False, for every work-item, once no path of the group lives.
 * Every work-item of the group must call it (barriers). */
ALWAYS_INLINE bool photon_trace(__global const float *tris, const PhotonPath *p, Hit *h,
                                __local float4 *ro, __local float4 *rd, __local float4 *rh,
                                __local uchar *kzs, __local int *sorted, __local int *kept)
{
    int lid = get_local_id(0);
    for (int l = 0; l < PHOTON_LANES; ++l) {
        int e = PHOTON_LANES * lid + l;
        kzs[e] = p[l].live ? dominant_axis(abs3(p[l].d)) : 3;
        ro[e] = (float4)(p[l].o, 0.0f);
        rd[e] = (float4)(p[l].d, 0.0f);
    }
    kz_sort(PHOTON_LANES * WG_SIZE, 0, kzs, sorted, kept);
    int m = *kept;
    if (m == 0)
        return false;
    int ray[8];
    int count = sorted_group8(m, sorted, ray);
    if (count > 0) {
        Ray r[8];
        Hit g[8];
        for (int l = 0; l < 8; ++l) {
            r[l] = make_ray(ro[ray[l]].xyz, rd[ray[l]].xyz);
            g[l].t = INFINITY;
            g[l].slot = -1;
        }
        flat_closest8(tris, r, g);
        for (int l = 0; l < count; ++l)
            rh[ray[l]] = (float4)(g[l].t, g[l].bary, as_float(g[l].slot));
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int l = 0; l < PHOTON_LANES; ++l) {
        float4 v = rh[PHOTON_LANES * lid + l];
        h[l].t = v.x;
        h[l].bary = v.yz;
        h[l].slot = as_int(v.w);
    }
    return true;
}
#else
/* The next hits of the live paths (a dead path's ray, with tmax 0, hits nothing). */
ALWAYS_INLINE void photon_trace(__global const float8 *nodes, __global const float *tris,
                                const PhotonPath *p, Hit *h)
{
    Ray r[PHOTON_LANES];
    for (int l = 0; l < PHOTON_LANES; ++l) {
        r[l] = make_ray(p[l].o, p[l].d);
        h[l].t = p[l].live ? INFINITY : 0.0f;
        h[l].slot = -1;
    }
    if (p[0].live && p[1].live)
        trace_pair(nodes, tris, &r[0], &h[0], &r[1], &h[1], true, false);
    else
        trace_closest(nodes, tris, p[0].live ? &r[0] : &r[1], p[0].live ? &h[0] : &h[1]);
}
#endif

/* PHOTON_LANES photon paths per work-item (photon_paths), their bounces traced together
 * while any lives, as the renderer's extend does (two paths beat one a work-item; a small
 * mesh's, by photon_trace, in the work-group's order of dominant axes); work-item 0 sums its
 * group's stored counts and adds them with one global atomic (a contended atomic per photon
 * is slow on PoCL, and a local atomic per work-item is an out-of-line call there;
 * docs/PERF.md: Photon cache: trace). Every work-item runs to the end: the barriers need
 * everyone. Host: launch
 * Accel.work_items(n) work-items. */
__kernel __attribute__((reqd_work_group_size(WG_SIZE, 1, 1)))
void trace_photons(int n, int depth, ulong seed, float scene_eps,
                            __global const float8 *nodes, SCENE_PARAMS, LIGHTS_PARAMS,
                            __global float4 *ph_pos, __global float4 *ph_flux,
                            __global uint *ph_key, __global uint *stored, float4 aim)
{
    __local uint wg_stored[WG_SIZE];
#if BVH_FLAT
    __local float4 ro[PHOTON_LANES * WG_SIZE], rd[PHOTON_LANES * WG_SIZE],
        rh[PHOTON_LANES * WG_SIZE];
    __local int sorted[PHOTON_LANES * WG_SIZE], kept;
    __local uchar kzs[PHOTON_LANES * WG_SIZE];
#endif
    SceneData sd = {SCENE_NAMES};
    int idx[PHOTON_LANES];
    photon_paths(n, idx);
    PhotonPath p[PHOTON_LANES];
    for (int l = 0; l < PHOTON_LANES; ++l) {
        p[l].live = false;
        p[l].stored = 0;
        p[l].o = p[l].d = (float3)(0.0f);
        if (idx[l] >= 0)
            photon_emit(&p[l], idx[l], depth, seed, scene_eps, light_rec, light_cdf,
                        num_lights, env, ph_key, aim);
    }
    for (int k = 0; k < depth; ++k) {
        Hit h[PHOTON_LANES];
#if BVH_FLAT
        if (!photon_trace(tris, p, h, ro, rd, rh, kzs, sorted, &kept))
            break;
#else
        if (!p[0].live && !p[1].live)
            break;
        photon_trace(nodes, tris, p, h);
#endif
        for (int l = 0; l < PHOTON_LANES; ++l)
            if (p[l].live)
                photon_bounce(&p[l], k, depth, &h[l], scene_eps, &sd, ph_pos, ph_flux,
                              ph_key);
    }
    uint mine = 0;
    for (int l = 0; l < PHOTON_LANES; ++l)
        mine += p[l].stored;
    wg_stored[get_local_id(0)] = mine;
    barrier(CLK_LOCAL_MEM_FENCE);
    if (get_local_id(0) == 0) {
        uint sum = 0;
        for (int k = 0; k < WG_SIZE; ++k)
            sum += wg_stored[k];
        if (sum)
            atomic_add(stored, sum);
    }
}

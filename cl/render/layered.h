/* layered.h - pbrt-v4's coated materials (coateddiffuse, coatedconductor): a dielectric
 * interface over a diffuse or conductor base, a slab of thickness t between them (sigma_t 1,
 * single-scattering albedo and a Henyey-Greenstein g), evaluated and sampled by random walks
 * through the slab as pbrt-v4's LayeredBxDF does (Guo et al. 2018's position-free method):
 *   - coated_sample follows one walk and returns its exact f / pdf ratio as the weight;
 *   - coated_f and coated_pdf are unbiased / approximate stochastic estimates whose random
 *     numbers are hashed from (wo, wi), so the pdf that MIS weighs a sampled direction by is
 *     the one NEE sees for it too and the weights still sum to one.
 * Included by bsdf.h under MAT_COATED. Directions: the coating's local frame, z towards the
 * outside; both sides act alike (wo below: both directions point-mirrored). Material fields:
 * ax, ay the interface's alphas; a the base's reflectance (diffuse) or Fresnel multiplier
 * (conductor); b, c the conductor's eta and k; base_alpha its (isotropic) alpha;
 * d = (albedo, g), e = (interface eta, thickness, max depth, samples). */
#ifndef CLCACHE_LAYERED_H
#define CLCACHE_LAYERED_H
#include "core/rng.h"

/* One sampled lobe: f (no cosine), the direction, its pdf (a probability for delta lobes),
 * flags BSDF_* (0: no sample). */
typedef struct {
    float3 f, wi;
    float pdf;
    int flags;
} Lobe;

ALWAYS_INLINE Lobe lobe_none(void)
{
    Lobe l;
    l.f = (float3)(0.0f);
    l.wi = (float3)(0.0f, 0.0f, 1.0f);
    l.pdf = 0.0f;
    l.flags = 0;
    return l;
}

ALWAYS_INLINE bool coat_top_smooth(Material m)
{
    return mx(m.ax, m.ay) < LAYER_SMOOTH_ALPHA;
}

ALWAYS_INLINE bool coat_base_smooth(Material m)
{
    return m.kind == MAT_KIND_COATEDCONDUCTOR && m.base_alpha < LAYER_SMOOTH_ALPHA;
}

/* Fresnel reflectance for cos_i on either side of an interface of index eta (below: the
 * indices swap), and the refracted cosine's magnitude. */
ALWAYS_INLINE float fresnel_either(float cos_i, float eta, float *cos_t)
{
    return cos_i >= 0.0f ? fresnel_dielectric(cos_i, eta, cos_t)
                         : fresnel_dielectric(-cos_i, 1.0f / eta, cos_t);
}

/* GGX visible-normal density of m for w on either side (the normals face up). */
ALWAYS_INLINE float coat_d_visible(Material m, float3 w, float3 h)
{
    return mf_d(h, m.ax, m.ay, false) * absf(dot3(w, h)) /
           ((1.0f + mf_lambda(w, m.ax, m.ay, false)) * absf(w.z));
}

/* ---- the interface: a smooth or GGX dielectric (pbrt-v4 DielectricBxDF), restricted to
 * the lobes in `allow` (BSDF_REFLECTION | BSDF_TRANSMISSION) when sampled -------------- */

/* The generalised half vector of wo, wi (facing up), or 0 if the pair is impossible. */
ALWAYS_INLINE float3 coat_half(float3 wo, float3 wi, float eta, float *etap)
{
    bool refl = wo.z * wi.z > 0.0f;
    *etap = refl ? 1.0f : (wo.z > 0.0f ? eta : 1.0f / eta);
    float3 h = wi * *etap + wo;
    float l = dot3(h, h);
    if (!(l > 0.0f) || wo.z == 0.0f || wi.z == 0.0f)
        return (float3)(0.0f);
    h *= 1.0f / SQRT(l);
    h = h.z < 0.0f ? -h : h;
    /* facets seen from behind by either direction */
    if (dot3(h, wi) * wi.z < 0.0f || dot3(h, wo) * wo.z < 0.0f)
        return (float3)(0.0f);
    return h;
}

ALWAYS_INLINE float3 coat_top_f(Material m, float3 wo, float3 wi, int mode)
{
    if (coat_top_smooth(m))
        return (float3)(0.0f);
    float etap;
    float3 h = coat_half(wo, wi, m.e.x, &etap);
    if (!(h.z > 0.0f))
        return (float3)(0.0f);
    float ct;
    float fr = fresnel_either(dot3(wo, h), m.e.x, &ct);
    float dg = mf_d(h, m.ax, m.ay, false) /
               (1.0f + mf_lambda(wo, m.ax, m.ay, false) + mf_lambda(wi, m.ax, m.ay, false));
    if (wo.z * wi.z > 0.0f)
        return (float3)(fr * dg / absf(4.0f * wo.z * wi.z));
    float den = dot3(wi, h) + dot3(wo, h) / etap;
    float ft = (1.0f - fr) * dg * absf(dot3(wi, h) * dot3(wo, h) / (wi.z * wo.z * den * den));
    return (float3)(mode == BSDF_RADIANCE ? ft / (etap * etap) : ft);
}

ALWAYS_INLINE float coat_top_pdf(Material m, float3 wo, float3 wi, int allow)
{
    if (coat_top_smooth(m))
        return 0.0f;
    float etap;
    float3 h = coat_half(wo, wi, m.e.x, &etap);
    if (!(h.z > 0.0f))
        return 0.0f;
    float ct;
    float r = fresnel_either(dot3(wo, h), m.e.x, &ct);
    float pr = (allow & BSDF_REFLECTION) ? r : 0.0f;
    float pt = (allow & BSDF_TRANSMISSION) ? 1.0f - r : 0.0f;
    if (!(pr + pt > 0.0f))
        return 0.0f;
    float dv = coat_d_visible(m, wo, h);
    if (wo.z * wi.z > 0.0f)
        return dv / (4.0f * absf(dot3(wo, h))) * pr / (pr + pt);
    float den = dot3(wi, h) + dot3(wo, h) / etap;
    return dv * absf(dot3(wi, h)) / (den * den) * pt / (pr + pt);
}

ALWAYS_INLINE Lobe coat_top_sample(Material m, float3 wo, float uc, float2 u, int mode,
                                   int allow)
{
    Lobe l = lobe_none();
    float eta = m.e.x;
    bool smooth = coat_top_smooth(m);
    float3 h = (float3)(0.0f, 0.0f, 1.0f);
    if (!smooth) {
        h = sample_ggx_visible(wo.z < 0.0f ? -wo : wo, m.ax, m.ay, u);
        if (!(h.z > 0.0f))
            return l;
    }
    float co = dot3(wo, h), ct;
    float r = fresnel_either(co, eta, &ct);
    float pr = (allow & BSDF_REFLECTION) ? r : 0.0f;
    float pt = (allow & BSDF_TRANSMISSION) ? 1.0f - r : 0.0f;
    if (!(pr + pt > 0.0f))
        return l;
    if (uc < pr / (pr + pt)) {
        l.wi = (2.0f * co) * h - wo;
        if (!(l.wi.z * wo.z > 0.0f))
            return l;
        if (smooth) {
            l.f = (float3)(r / absf(l.wi.z));
            l.pdf = pr / (pr + pt);
            l.flags = BSDF_SPECULAR | BSDF_REFLECTION;
        } else {
            l.f = coat_top_f(m, wo, l.wi, mode);
            l.pdf = coat_d_visible(m, wo, h) / (4.0f * absf(co)) * pr / (pr + pt);
            l.flags = BSDF_GLOSSY | BSDF_REFLECTION;
        }
        return l;
    }
    /* refraction through h: the index ratio etap across it, from wo's side */
    float etap = co >= 0.0f ? eta : 1.0f / eta;
    float3 n = co >= 0.0f ? h : -h;
    if (!(ct > 0.0f))
        return l; /* total internal reflection */
    l.wi = -wo / etap + (absf(co) / etap - ct) * n;
    if (!(l.wi.z * wo.z < 0.0f))
        return l;
    if (smooth) {
        float ft = (1.0f - r) / absf(l.wi.z);
        l.f = (float3)(mode == BSDF_RADIANCE ? ft / (etap * etap) : ft);
        l.pdf = pt / (pr + pt);
        l.flags = BSDF_SPECULAR | BSDF_TRANSMISSION;
    } else {
        l.f = coat_top_f(m, wo, l.wi, mode);
        float den = dot3(l.wi, h) + co / etap;
        l.pdf = coat_d_visible(m, wo, h) * absf(dot3(l.wi, h)) / (den * den) * pt / (pr + pt);
        l.flags = BSDF_GLOSSY | BSDF_TRANSMISSION;
    }
    return l;
}

/* ---- the base: Lambertian or a (rough) conductor, reflecting on either side ----------- */

#if MAT_COATEDCONDUCTOR
ALWAYS_INLINE Material coat_base_conductor(Material m)
{
    Material c = m; /* conductor_eval/_sample's fields: a, b, c, alphas, GGX correlated G */
    c.ax = c.ay = m.base_alpha;
    c.flags = 0;
    return c;
}
#endif

ALWAYS_INLINE float3 coat_base_f(Material m, float3 wo, float3 wi)
{
    if (!(wo.z * wi.z > 0.0f))
        return (float3)(0.0f);
    if (m.kind == MAT_KIND_COATEDDIFFUSE)
        return m.a * INV_PI_F;
#if MAT_COATEDCONDUCTOR
    if (!coat_base_smooth(m)) {
        float s = wo.z < 0.0f ? -1.0f : 1.0f, p;
        return conductor_eval(coat_base_conductor(m), wo * s, wi * s, &p);
    }
#endif
    return (float3)(0.0f);
}

ALWAYS_INLINE float coat_base_pdf(Material m, float3 wo, float3 wi)
{
    if (!(wo.z * wi.z > 0.0f) || coat_base_smooth(m))
        return 0.0f;
    if (m.kind == MAT_KIND_COATEDDIFFUSE)
        return absf(wi.z) * INV_PI_F;
    float p = 0.0f;
#if MAT_COATEDCONDUCTOR
    float s = wo.z < 0.0f ? -1.0f : 1.0f;
    conductor_eval(coat_base_conductor(m), wo * s, wi * s, &p);
#endif
    return p;
}

ALWAYS_INLINE Lobe coat_base_sample(Material m, float3 wo, float2 u)
{
    Lobe l = lobe_none();
    float s = wo.z < 0.0f ? -1.0f : 1.0f;
    float3 w = wo * s;
    if (m.kind == MAT_KIND_COATEDDIFFUSE) {
        l.wi = sample_cosine_local(u, &l.pdf) * s;
        l.f = m.a * INV_PI_F;
        l.flags = l.pdf > 0.0f ? BSDF_DIFFUSE | BSDF_REFLECTION : 0;
        return l;
    }
#if MAT_COATEDCONDUCTOR
    if (coat_base_smooth(m)) {
        l.wi = reflect_z(wo);
        l.f = m.a * fresnel_conductor(absf(wo.z), m.b, m.c) / absf(wo.z);
        l.pdf = 1.0f;
        l.flags = BSDF_SPECULAR | BSDF_REFLECTION;
        return l;
    }
    float3 v;
    float p = 0.0f;
    float3 wgt = conductor_sample(coat_base_conductor(m), w, u, &v, &p);
    if (!(p > 0.0f) || !(max3(wgt) > 0.0f))
        return l;
    l.wi = v * s;
    l.pdf = p;
    l.f = wgt * (p / absf(v.z));
    l.flags = BSDF_GLOSSY | BSDF_REFLECTION;
#endif
    return l;
}

/* ---- the slab ------------------------------------------------------------------------- */

/* Transmittance across a height dz along w (sigma_t = 1). */
ALWAYS_INLINE float slab_tr(float dz, float3 w)
{
    return absf(dz) <= FLT_MIN ? 1.0f : exp(-absf(dz / w.z));
}

/* Henyey-Greenstein for the directions a (back along the walk) and b (on): g > 0 scatters
 * forward, b near -a. */
ALWAYS_INLINE float hg_phase(float3 a, float3 b, float g)
{
    float d = 1.0f + g * g + 2.0f * g * dot3(a, b);
    return (1.0f - g * g) / (4.0f * PI_F * d * SQRT(mx(d, 1e-12f)));
}

ALWAYS_INLINE float3 hg_sample(float3 a, float g, float2 u)
{
    float mu; /* cos of the angle to -a */
    if (absf(g) < 1e-3f) {
        mu = 1.0f - 2.0f * u.x;
    } else {
        float q = (1.0f - g * g) / (1.0f - g + 2.0f * g * u.x);
        mu = (1.0f + g * g - q * q) / (2.0f * g);
    }
    mu = mn(mx(mu, -1.0f), 1.0f);
    float st = SQRT(mx(0.0f, 1.0f - mu * mu));
    float2 cs = cos_sin_2pi(u.y);
    float3 s, t, f = -a;
    onb(f, &s, &t);
    return st * cs.x * s + st * cs.y * t + mu * f;
}

ALWAYS_INLINE float power2(float a, float b)
{
    return a * a / (a * a + b * b);
}

ALWAYS_INLINE ulong dir_bits(float3 a, float b)
{
    return ((ulong)as_uint(a.x) << 32 | (ulong)as_uint(a.y)) ^
           hash64((ulong)as_uint(a.z) << 32 | (ulong)as_uint(b));
}

/* The walk's random numbers: a stream hashed from the two directions (and a salt). */
ALWAYS_INLINE ulong coat_rng(float3 a, float3 b, ulong salt)
{
    return rng_seed(salt, dir_bits(a, b.x), ((ulong)as_uint(b.y) << 32) | as_uint(b.z));
}

ALWAYS_INLINE float3 coat_albedo(Material m)
{
    return m.d.xyz;
}

ALWAYS_INLINE bool coat_scatters(Material m)
{
    return max3(m.d.xyz) > 0.0f;
}

/* f(wo, wi): pbrt-v4's estimator (reflection at the interface; then e.z-bounded walks from
 * wo, each joined at every base or medium vertex to a direction sampled from wi with MIS).
 * The joins out through a rough interface weigh by the density of the inside direction drawn
 * from wi, as the joins from wi do; pbrt-v4 uses the reverse direction's there, and its two
 * weights then do not sum to one (tests/test_coated.py measures it). */
ALWAYS_INLINE float3 coated_f(Material m, float3 wo, float3 wi, int mode)
{
    if (wo.z < 0.0f) {
        wo = -wo;
        wi = -wi;
    }
    if (!(wi.z > 0.0f) || !(wo.z > 0.0f))
        return (float3)(0.0f); /* the base transmits nothing */
    float thick = mx(m.e.y, FLT_MIN), g = m.d.w;
    int depth_max = (int)m.e.z, ns = mxi((int)m.e.w, 1);
    bool top_spec = coat_top_smooth(m), base_spec = coat_base_smooth(m);
    int rmode = mode == BSDF_RADIANCE ? BSDF_IMPORTANCE : BSDF_RADIANCE;
    float3 f = (float)ns * coat_top_f(m, wo, wi, mode);
    ulong st = coat_rng(wo, wi, 0x1a7e2edUL);
    for (int s = 0; s < ns; ++s) {
        Lobe wos = coat_top_sample(m, wo, rng_float(&st), rng_float2(&st), mode,
                                   BSDF_TRANSMISSION);
        Lobe wis = coat_top_sample(m, wi, rng_float(&st), rng_float2(&st), rmode,
                                   BSDF_TRANSMISSION);
        if (!wos.flags || !wis.flags || !(wos.pdf > 0.0f) || !(wis.pdf > 0.0f))
            continue;
        float3 beta = wos.f * (absf(wos.wi.z) / wos.pdf);
        float3 wis_w = wis.f * (1.0f / wis.pdf); /* the join's factor from wi's side */
        float z = thick;
        float3 w = wos.wi;
        for (int depth = 0; depth < depth_max; ++depth) {
            if (depth > 3 && max3(beta) < 0.25f) {
                float q = mx(0.0f, 1.0f - max3(beta));
                if (rng_float(&st) < q)
                    break;
                beta /= 1.0f - q;
            }
            if (!coat_scatters(m)) {
                z = z == thick ? 0.0f : thick;
                beta *= slab_tr(thick, w);
            } else {
                float dz = -log(1.0f - rng_float(&st)) * absf(w.z);
                float zp = w.z > 0.0f ? z + dz : z - dz;
                if (zp == z)
                    continue;
                if (0.0f < zp && zp < thick) {
                    /* a medium vertex: joined to wis through the interface, then scattered */
                    float ph = hg_phase(-w, -wis.wi, g);
                    float wt = top_spec ? 1.0f : power2(wis.pdf, ph);
                    f += beta * coat_albedo(m) * (ph * wt * slab_tr(zp - thick, wis.wi)) *
                         wis_w;
                    float3 nw = hg_sample(-w, g, rng_float2(&st));
                    if (nw.z == 0.0f)
                        continue;
                    float pp = hg_phase(-w, nw, g);
                    beta *= coat_albedo(m); /* p / pdf = 1 */
                    w = nw;
                    z = zp;
                    if (z < thick && w.z > 0.0f && !top_spec) {
                        float3 fx = coat_top_f(m, -w, wi, mode);
                        if (max3(fx) > 0.0f) {
                            float wt2 = power2(pp, coat_top_pdf(m, wi, -w, BSDF_TRANSMISSION));
                            f += beta * fx * (slab_tr(zp - thick, w) * wt2);
                        }
                    }
                    continue;
                }
                z = mn(mx(zp, 0.0f), thick);
            }
            if (z == thick) { /* inside the interface: reflected back down */
                Lobe bs = coat_top_sample(m, -w, rng_float(&st), rng_float2(&st), mode,
                                          BSDF_REFLECTION);
                if (!bs.flags || !(bs.pdf > 0.0f))
                    break;
                beta *= bs.f * (absf(bs.wi.z) / bs.pdf);
                w = bs.wi;
            } else { /* the base */
                if (!base_spec) {
                    float pb = coat_base_pdf(m, -w, -wis.wi);
                    float wt = top_spec ? 1.0f : power2(wis.pdf, pb);
                    f += beta * coat_base_f(m, -w, -wis.wi) *
                         (absf(wis.wi.z) * wt * slab_tr(thick, wis.wi)) * wis_w;
                }
                Lobe bs = coat_base_sample(m, -w, rng_float2(&st));
                if (!bs.flags || !(bs.pdf > 0.0f))
                    break;
                beta *= bs.f * (absf(bs.wi.z) / bs.pdf);
                w = bs.wi;
                if (!top_spec) {
                    float3 fx = coat_top_f(m, -w, wi, mode);
                    if (max3(fx) > 0.0f) {
                        float wt = base_spec ? 1.0f
                                             : power2(bs.pdf, coat_top_pdf(m, wi, -w,
                                                                           BSDF_TRANSMISSION));
                        f += beta * fx * (slab_tr(thick, bs.wi) * wt);
                    }
                }
            }
        }
    }
    return f / (float)ns;
}

/* pdf(wo, wi): pbrt-v4's estimate (interface reflection plus the transmit-reflect-transmit
 * term), mixed 9 : 1 with the uniform sphere so no direction has pdf 0. */
ALWAYS_INLINE float coated_pdf(Material m, float3 wo, float3 wi)
{
    if (wo.z < 0.0f) {
        wo = -wo;
        wi = -wi;
    }
    int ns = mxi((int)m.e.w, 1);
    float sum = 0.0f;
    if (wi.z > 0.0f && wo.z > 0.0f) {
        bool top_spec = coat_top_smooth(m), base_spec = coat_base_smooth(m);
        sum = (float)ns * coat_top_pdf(m, wo, wi, BSDF_REFLECTION);
        ulong st = coat_rng(wi, wo, 0x9dfUL);
        for (int s = 0; s < ns; ++s) {
            Lobe wos = coat_top_sample(m, wo, rng_float(&st), rng_float2(&st), BSDF_RADIANCE,
                                       BSDF_TRANSMISSION);
            Lobe wis = coat_top_sample(m, wi, rng_float(&st), rng_float2(&st),
                                       BSDF_IMPORTANCE, BSDF_TRANSMISSION);
            if (!wos.flags || !wis.flags || !(wos.pdf > 0.0f) || !(wis.pdf > 0.0f))
                continue;
            if (top_spec) {
                sum += coat_base_pdf(m, -wos.wi, -wis.wi);
                continue;
            }
            Lobe rs = coat_base_sample(m, -wos.wi, rng_float2(&st));
            if (!rs.flags || !(rs.pdf > 0.0f))
                continue;
            float tp = coat_top_pdf(m, -rs.wi, wi, BSDF_REFLECTION | BSDF_TRANSMISSION);
            if (base_spec) {
                sum += tp;
            } else {
                float rp = coat_base_pdf(m, -wos.wi, -wis.wi);
                sum += power2(wis.pdf, rp) * rp + power2(rs.pdf, tp) * tp;
            }
        }
    }
    return 0.1f * (0.25f * INV_PI_F) + 0.9f * sum / (float)ns;
}

/* Samples the coating: the interface, and if it transmits, one walk until it leaves. The
 * weight is the walk's f |cos| / pdf; *pdf = coated_pdf (for MIS), 0 for a path of delta
 * lobes only. */
ALWAYS_INLINE float3 coated_sample(Material m, float3 wo, float3 u, float3 *wi, float *pdf,
                                   int *flags, int mode)
{
    float sg = wo.z < 0.0f ? -1.0f : 1.0f;
    wo *= sg;
    *flags = 0;
    *pdf = 0.0f;
    Lobe bs = coat_top_sample(m, wo, u.z, u.xy, mode,
                              BSDF_REFLECTION | BSDF_TRANSMISSION);
    if (!bs.flags || !(bs.pdf > 0.0f))
        return (float3)(0.0f);
    int lobe = m.kind == MAT_KIND_COATEDDIFFUSE ? BSDF_DIFFUSE : BSDF_GLOSSY;
    if (bs.flags & BSDF_REFLECTION) {
        *wi = bs.wi * sg;
        *flags = bs.flags;
        if (!(bs.flags & BSDF_SPECULAR))
            *pdf = coated_pdf(m, wo, bs.wi);
        return bs.f * (absf(bs.wi.z) / bs.pdf);
    }
    float thick = mx(m.e.y, FLT_MIN), g = m.d.w;
    int depth_max = (int)m.e.z;
    bool spec = (bs.flags & BSDF_SPECULAR) != 0;
    /* the walk's f / pdf as one ratio: apart, both overflow float32 within a few dozen
     * bounces off sharp lobes */
    float3 beta = bs.f * (absf(bs.wi.z) / bs.pdf), w = bs.wi;
    float z = thick;
    ulong st = coat_rng(wo, u, 0x5a3b1eUL);
    for (int depth = 0; depth < depth_max; ++depth) {
        float rr = max3(beta);
        if (depth > 3 && rr < 0.25f) {
            float q = mx(0.0f, 1.0f - rr);
            if (rng_float(&st) < q)
                return (float3)(0.0f);
            beta /= 1.0f - q;
        }
        if (w.z == 0.0f)
            return (float3)(0.0f);
        if (coat_scatters(m)) {
            float dz = -log(1.0f - rng_float(&st)) * absf(w.z);
            float zp = w.z > 0.0f ? z + dz : z - dz;
            if (zp == z)
                return (float3)(0.0f);
            if (0.0f < zp && zp < thick) {
                float3 nw = hg_sample(-w, g, rng_float2(&st));
                if (nw.z == 0.0f)
                    return (float3)(0.0f);
                beta *= coat_albedo(m); /* p / pdf = 1 */
                spec = false;
                w = nw;
                z = zp;
                continue;
            }
            z = mn(mx(zp, 0.0f), thick);
        } else {
            z = z == thick ? 0.0f : thick;
            beta *= slab_tr(thick, w);
        }
        Lobe s = z == 0.0f ? coat_base_sample(m, -w, rng_float2(&st))
                           : coat_top_sample(m, -w, rng_float(&st), rng_float2(&st), mode,
                                             BSDF_REFLECTION | BSDF_TRANSMISSION);
        if (!s.flags || !(s.pdf > 0.0f) || s.wi.z == 0.0f)
            return (float3)(0.0f);
        beta *= s.f * (1.0f / s.pdf);
        spec = spec && (s.flags & BSDF_SPECULAR);
        w = s.wi;
        if (s.flags & BSDF_TRANSMISSION) { /* out through the interface */
            if (!(w.z > 0.0f))
                return (float3)(0.0f);
            *wi = w * sg;
            *flags = BSDF_REFLECTION | (spec ? BSDF_SPECULAR : lobe);
            if (!spec)
                *pdf = coated_pdf(m, wo, w);
            return beta * absf(w.z);
        }
        beta *= absf(w.z);
    }
    return (float3)(0.0f);
}

#endif

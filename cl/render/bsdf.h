/* bsdf.h - the BSDFs a scene may use, each compiled in only when the scene needs it
 * (-DMAT_<KIND>=1 from clcache/render/materials.py; shared helpers under the union of their
 * users).
 *
 * Frame: every direction here is a unit vector in the LOCAL shading frame, pointing away from
 * the surface, z = the shading normal as the geometry gives it (NOT turned towards wo; see
 * Frame below). wo may lie below (z < 0):
 *   - dielectric: wo.z > 0 enters the medium (relative eta = eta), wo.z < 0 leaves it (1/eta);
 *   - every other kind is two-sided in the pbrt sense: its reflection lobes act on the side of
 *     wo (the frame is mirrored through z = 0), unless the material is one-sided (Mitsuba's
 *     BSDFs without a "twosided" wrapper): then wo.z <= 0 is black (Mitsuba 3 decides on the
 *     shading frame's cos theta too). The dielectric is two-sided always, as in Mitsuba.
 *   Light leaks through shading normals (wo, wi on one side of ns but not of ng) are the
 *   integrator's business.
 *
 * bsdf_eval returns f (without the cosine) and the solid-angle pdf with which bsdf_sample
 * would pick wi (0 for delta lobes, which eval never sees). bsdf_sample returns the weight
 * f |cos wi| / pdf directly (delta lobes: the weight, pdf = 0 meaning "no MIS"), so a caller
 * never divides by a pdf; flags say which lobe was sampled; a failed sample returns weight 0,
 * pdf 0, flags 0. u.xy place the direction, u.z picks the lobe (dielectric reflect/refract,
 * substrate diffuse/glossy, uber pass-through/mirror/diffuse/glossy).
 *
 * Material record (MAT_STRIDE float4 per material; its constants are defined once, in
 * clcache/core/layouts.py, and the layout documented in clcache/render/materials.py, which
 * packs it; tests/test_bsdf.py checks that these offsets agree with it). */
#ifndef CLCACHE_BSDF_H
#define CLCACHE_BSDF_H
#include "core/sampling.h"
#include "render/textures.h"
#include "core/layouts.h" /* MAT_*: the material records' layout (clcache/core/layouts.py) */

#define MAT_COATED (MAT_COATEDDIFFUSE || MAT_COATEDCONDUCTOR)
#define LAYER_SMOOTH_ALPHA 1e-3f /* a coating's lobe below this is delta (pbrt-v4's
                                  * EffectivelySmooth) */

/* bsdf_sample's *flags */
#define BSDF_REFLECTION 1
#define BSDF_TRANSMISSION 2
#define BSDF_DIFFUSE 4
#define BSDF_GLOSSY 8
#define BSDF_SPECULAR 16 /* a delta lobe: pdf = 0, no MIS, no NEE */
#define BSDF_STRAIGHT 32 /* straight through (wi = -wo: uber's pass-through), no scattering */

/* bsdf_sample's mode: what the path carries (pbrt's TransportMode). Only refraction differs:
 * radiance is scaled by (eta_i / eta_t)^2, importance (photons from lights) is not. */
#define BSDF_RADIANCE 0
#define BSDF_IMPORTANCE 1

/* A material with its textures resolved at one hit (material_load).
 *   diffuse:    a = reflectance
 *   dielectric: b.x = eta (interior / exterior)
 *   mirror:     a = reflectance
 *   conductor:  a = reflectance multiplier, b = eta, c = k, ax, ay = alpha_u, alpha_v
 *   substrate:  a = Kd, b = Ks, ax, ay = alpha_u, alpha_v
 *   uber:       a = Kd, b = opacity, c = Ks, d = (Kr, eta), e = Kt, ax, ay = alpha (Ks's
 *               GGX)
 *   plastic:    a = Kd, b = Ks, c.x = eta (1.5), ax = ay = alpha
 *   roughplastic: a = Kd, b = Ks, c = (eta, internal reflectance, specular sampling weight),
 *               ax = ay = alpha, table: its coating's transmittance (64 values)
 *   coateddiffuse / coatedconductor: see render/layered.h */
typedef struct {
    int kind, flags;
    float ax, ay;
    float3 a, b, c;
#if MAT_ROUGHPLASTIC
    __global const float *table;
#endif
#if MAT_UBER || MAT_COATED
    float4 d, e;
#endif
#if MAT_COATED
    float base_alpha;
#endif
} Material;

/* ---- shading frame --------------------------------------------------------------------- */

typedef struct {
    float3 s, t, n;
} Frame;

/* Frame about unit n with an arbitrary (but deterministic) tangent. */
ALWAYS_INLINE Frame frame_make(float3 n)
{
    Frame f;
    f.n = n;
    onb(n, &f.s, &f.t);
    return f;
}

/* Frame about unit n with s along dpdu projected onto the tangent plane (pbrt's convention
 * for anisotropic roughness: alpha_u along dp/du); frame_make(n) if dpdu is degenerate. */
ALWAYS_INLINE Frame frame_from_tangent(float3 n, float3 dpdu)
{
    float3 s = unit3(dpdu - n * dot3(n, dpdu));
    if (!(dot3(s, s) > 0.5f))
        return frame_make(n);
    Frame f;
    f.n = n;
    f.s = s;
    f.t = cross3(n, s);
    return f;
}

ALWAYS_INLINE float3 frame_to_local(Frame f, float3 v)
{
    return (float3)(dot3(v, f.s), dot3(v, f.t), dot3(v, f.n));
}

ALWAYS_INLINE float3 frame_to_world(Frame f, float3 v)
{
    return v.x * f.s + v.y * f.t + v.z * f.n;
}

/* ---- loading --------------------------------------------------------------------------- */

ALWAYS_INLINE float3 material_slot(float4 slot, float2 uv, __global const float4 *tex_records,
                                   __global const tex_texel_t *texels)
{
#if TEX_ANY
    int t = (int)slot.w;
    if (t >= 0)
        return slot.xyz * tex_eval(tex_records, texels, t, uv);
#endif
    return slot.xyz;
}

#if MAT_MASK
/* An alpha-masked material's opacity at uv (MAT_FLAG_MASKED): the luminance of its mask slot
 * (a texture's rgb, as pbrt-v3 reads a float image texture). */
ALWAYS_INLINE float material_alpha(__global const float4 *materials, int id, float2 uv,
                                   __global const float4 *tex_records,
                                   __global const tex_texel_t *texels)
{
    float3 a = material_slot(materials[MAT_STRIDE * id + MAT_SLOT_MASK], uv, tex_records,
                             texels);
    return mn(mx(0.2126f * a.x + 0.7152f * a.y + 0.0722f * a.z, 0.0f), 1.0f);
}
#endif

/* A material's kind and flags, which no texture changes. */
ALWAYS_INLINE void material_kind(__global const float4 *materials, int id, int *kind,
                                 int *flags)
{
    float4 h = materials[MAT_STRIDE * id + MAT_SLOT_HEADER];
    *kind = (int)h.x;
    *flags = (int)h.y;
}

/* Material id with its textures evaluated at uv. The two texture buffers are those of
 * clcache/render/textures.py's pack_textures (a dummy buffer each when the scene has no
 * texture). */
ALWAYS_INLINE Material material_load(__global const float4 *materials, int id, float2 uv,
                                     __global const float4 *tex_records,
                                     __global const tex_texel_t *texels)
{
    __global const float4 *p = materials + MAT_STRIDE * id;
    float4 h = p[MAT_SLOT_HEADER];
    Material m;
    material_kind(materials, id, &m.kind, &m.flags);
    m.ax = h.z;
    m.ay = h.w;
    m.a = material_slot(p[MAT_SLOT_A], uv, tex_records, texels);
    m.b = material_slot(p[MAT_SLOT_B], uv, tex_records, texels);
    float4 c = p[MAT_SLOT_C];
    m.c = c.xyz;
#if MAT_UBER
    if (m.kind == MAT_KIND_UBER) { /* Ks may be a texture */
        m.c = material_slot(c, uv, tex_records, texels);
        m.d = p[MAT_SLOT_D];
        m.e = (float4)(material_slot(p[MAT_SLOT_E], uv, tex_records, texels), 0.0f);
    }
#endif
#if MAT_COATED
    if (m.kind == MAT_KIND_COATEDDIFFUSE || m.kind == MAT_KIND_COATEDCONDUCTOR) {
        m.base_alpha = c.w;
        m.d = p[MAT_SLOT_D];
        m.e = p[MAT_SLOT_E];
    }
#endif
#if MAT_ROUGHPLASTIC
    m.table = (__global const float *)(materials + (c.w >= 0.0f ? (int)c.w : 0));
#endif
    return m;
}

/* Is this a surface at which the photon cache stores and is read? Only the Lambertian kind:
 * the cache answers with (albedo / pi) x irradiance, which is what a diffuse surface
 * reflects whatever wo. Substrate (FresnelBlend) is not: at the scenes' alpha = 0.15 its
 * Ks lobe is a view-dependent highlight that an irradiance estimate cannot reproduce, and
 * pbrt-v3 classes it BSDF_GLOSSY; the diffuse part alone would lose the highlight. Uber is
 * not either: its pass-through is a delta lobe that must be traced. */
ALWAYS_INLINE bool bsdf_is_diffuse(int kind)
{
    return kind == MAT_KIND_DIFFUSE;
}

/* Albedo for the cache's (albedo / pi) x irradiance at a bsdf_is_diffuse surface. */
ALWAYS_INLINE float3 bsdf_diffuse_reflectance(Material m)
{
    return m.a;
}

/* The kinds a caustic chain goes on through (light -> these+ -> diffuse: the caustic cache's
 * photons): the mirror, dielectrics and conductors, whose every lobe is delta or glossy;
 * mixed kinds (substrate, plastics, uber) end it, as diffuse does. */
ALWAYS_INLINE bool bsdf_chains(int kind)
{
    return kind == MAT_KIND_MIRROR || kind == MAT_KIND_DIELECTRIC || kind == MAT_KIND_CONDUCTOR;
}

/* The lobes a caustic chain goes on by: delta ones, and glossy ones too with CAUSTIC_GLOSSY
 * (light off rough metal or rough glass onto a diffuse surface). */
#if CAUSTIC_GLOSSY
#define CAUSTIC_LOBES (BSDF_SPECULAR | BSDF_GLOSSY)
#else
#define CAUSTIC_LOBES BSDF_SPECULAR
#endif

/* Only delta lobes (no next-event estimation possible): mirror, dielectric, smooth conductor.
 * Uber has a diffuse lobe beside its pass-through, so it is not. */
ALWAYS_INLINE bool bsdf_is_delta(Material m)
{
#if MAT_ROUGH_DIELECTRIC
    if (m.kind == MAT_KIND_DIELECTRIC && m.ax > 0.0f)
        return false;
#endif
#if MAT_COATEDCONDUCTOR
    /* smooth coating, smooth metal, a clear slab: every path through it is delta */
    if (m.kind == MAT_KIND_COATEDCONDUCTOR)
        return mx(m.ax, m.ay) < LAYER_SMOOTH_ALPHA && m.base_alpha < LAYER_SMOOTH_ALPHA &&
               !(max3(m.d.xyz) > 0.0f);
#endif
    return m.kind == MAT_KIND_MIRROR || m.kind == MAT_KIND_DIELECTRIC ||
           (m.kind == MAT_KIND_CONDUCTOR && (m.flags & MAT_FLAG_SMOOTH) != 0);
}

/* ---- shared helpers -------------------------------------------------------------------- */

ALWAYS_INLINE float3 sqrt3(float3 a)
{
    return (float3)(SQRT(a.x), SQRT(a.y), SQRT(a.z));
}

ALWAYS_INLINE float3 mx3(float3 a, float b)
{
    return (float3)(mx(a.x, b), mx(a.y, b), mx(a.z, b));
}

ALWAYS_INLINE float3 clamp01_3(float3 a)
{
    return (float3)(mn(mx(a.x, 0.0f), 1.0f), mn(mx(a.y, 0.0f), 1.0f), mn(mx(a.z, 0.0f), 1.0f));
}

ALWAYS_INLINE float pow5(float x)
{
    float x2 = x * x;
    return x2 * x2 * x;
}

/* Mirror of w about the local normal (0, 0, 1). */
ALWAYS_INLINE float3 reflect_z(float3 w)
{
    return (float3)(-w.x, -w.y, w.z);
}

#if MAT_DIELECTRIC || MAT_PLASTIC || MAT_ROUGHPLASTIC || MAT_UBER || MAT_COATED
/* Unpolarised Fresnel reflectance of a dielectric interface (pbrt-v3 FrDielectric):
 * cos_i >= 0 on the incident side, eta = eta_t / eta_i. Sets *cos_t >= 0 of the refracted
 * direction; total internal reflection: returns 1, *cos_t = 0. */
ALWAYS_INLINE float fresnel_dielectric(float cos_i, float eta, float *cos_t)
{
    cos_i = mn(cos_i, 1.0f);
    float sin2_t = (1.0f - cos_i * cos_i) / (eta * eta);
    if (sin2_t >= 1.0f) {
        *cos_t = 0.0f;
        return 1.0f;
    }
    float ct = SQRT(1.0f - sin2_t);
    *cos_t = ct;
    float r_par = (eta * cos_i - ct) / (eta * cos_i + ct);
    float r_perp = (cos_i - eta * ct) / (cos_i + eta * ct);
    return 0.5f * (r_par * r_par + r_perp * r_perp);
}
#endif

#if MAT_CONDUCTOR || MAT_COATEDCONDUCTOR
/* Exact Fresnel reflectance of a conductor with complex index eta + i k relative to the
 * outside, per channel (pbrt-v3 FrConductor; equal to Mitsuba 3's fresnel_conductor). */
ALWAYS_INLINE float3 fresnel_conductor(float cos_i, float3 eta, float3 k)
{
    float c = mn(mx(cos_i, 0.0f), 1.0f);
    float c2 = c * c, s2 = 1.0f - c2;
    float3 e2 = eta * eta, k2 = k * k;
    float3 t0 = e2 - k2 - s2;
    float3 a2b2 = sqrt3(t0 * t0 + 4.0f * e2 * k2);
    float3 t1 = a2b2 + c2;
    float3 a = sqrt3(mx3(0.5f * (a2b2 + t0), 0.0f));
    float3 t2 = (2.0f * c) * a;
    float3 rs = (t1 - t2) / (t1 + t2);
    float3 t3 = c2 * a2b2 + s2 * s2;
    float3 t4 = t2 * s2;
    float3 rp = rs * (t3 - t4) / (t3 + t4);
    return 0.5f * (rp + rs);
}
#endif

#if MAT_MICROFACET
/* Solid-angle pdf of the microfacet normal m chosen for wo (wo.z > 0, wo.m > 0): GGX samples
 * visible normals, Beckmann normals by D cos (sampling.h). */
ALWAYS_INLINE float mf_pdf_m(float3 wo, float3 m, float ax, float ay, bool beckmann)
{
    return beckmann ? pdf_beckmann_normal(m, ax, ay) : pdf_ggx_visible(wo, m, ax, ay);
}

ALWAYS_INLINE float3 mf_sample_m(float3 wo, float ax, float ay, bool beckmann, float2 u)
{
    return beckmann ? sample_beckmann_normal(ax, ay, u) : sample_ggx_visible(wo, ax, ay, u);
}

/* Smith's masking-shadowing from the two directions' Lambdas: height-correlated
 * 1 / (1 + lo + li) as pbrt, or Mitsuba 3's separable G1 G1 (MAT_FLAG_SEPARABLE; a few per
 * cent apart at grazing angles). */
ALWAYS_INLINE float mf_g(int flags, float lo, float li)
{
    return (flags & MAT_FLAG_SEPARABLE) ? 1.0f / ((1.0f + lo) * (1.0f + li))
                                        : 1.0f / (1.0f + lo + li);
}
#endif

/* ---- per-kind lobes, on the upper side (wo.z > 0) -------------------------------------- */

#if MAT_CONDUCTOR || MAT_COATEDCONDUCTOR
/* Rough conductor (pbrt-v3 MicrofacetReflection, Mitsuba 3 roughconductor):
 * f = R F(wi.h) D(h) G(wo, wi) / (4 cos_o cos_i), G by mf_g (the file format's). */
ALWAYS_INLINE float3 conductor_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    float3 h = unit3(wo + wi);
    float c = dot3(wo, h);
    if (!(c > 0.0f))
        return (float3)(0.0f);
    bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
    float d = mf_d(h, m.ax, m.ay, bk);
    *pdf = mf_pdf_m(wo, h, m.ax, m.ay, bk) / (4.0f * c);
    float g = mf_g(m.flags, mf_lambda(wo, m.ax, m.ay, bk), mf_lambda(wi, m.ax, m.ay, bk));
    float3 fr = m.a * fresnel_conductor(c, m.b, m.c);
    return fr * (d * g / (4.0f * wo.z * wi.z));
}

ALWAYS_INLINE float3 conductor_sample(Material m, float3 wo, float2 u, float3 *wi, float *pdf)
{
    bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
    float3 h = mf_sample_m(wo, m.ax, m.ay, bk, u);
    float c = dot3(wo, h);
    float3 w = (2.0f * c) * h - wo;
    *wi = w;
    if (!(c > 0.0f) || !(w.z > 0.0f))
        return (float3)(0.0f);
    float lo = mf_lambda(wo, m.ax, m.ay, bk), li = mf_lambda(w, m.ax, m.ay, bk);
    float3 fr = m.a * fresnel_conductor(c, m.b, m.c);
    float d = mf_d(h, m.ax, m.ay, bk);
    if (bk) {
        /* pdf = D cos_m / (4 wo.h); weight = f cos_i / pdf = F G (wo.h) / (cos_o cos_m) */
        *pdf = d * h.z / (4.0f * c);
        return fr * (c * mf_g(m.flags, lo, li) / (wo.z * h.z));
    }
    /* pdf = G1(wo) D / (4 cos_o); weight = F G / G1(wo) */
    *pdf = d / ((1.0f + lo) * 4.0f * wo.z);
    return fr * ((1.0f + lo) * mf_g(m.flags, lo, li));
}
#endif

#if MAT_SUBSTRATE
/* pbrt-v3 FresnelBlend (Ashikhmin & Shirley 2000): Kd = a, Ks = b. */
ALWAYS_INLINE float3 substrate_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
    float3 diffuse = (28.0f / (23.0f * PI_F)) * m.a * (1.0f - m.b) *
                     ((1.0f - pow5(1.0f - 0.5f * wi.z)) * (1.0f - pow5(1.0f - 0.5f * wo.z)));
    float3 h = unit3(wo + wi);
    float c = dot3(wi, h);
    float pdf_d = wi.z * INV_PI_F;
    if (!(c > 0.0f)) {
        *pdf = 0.5f * pdf_d;
        return diffuse;
    }
    float d = mf_d(h, m.ax, m.ay, bk);
    float3 schlick = m.b + pow5(1.0f - c) * (1.0f - m.b);
    float3 spec = schlick * (d / (4.0f * c * mx(wi.z, wo.z)));
    *pdf = 0.5f * (pdf_d + mf_pdf_m(wo, h, m.ax, m.ay, bk) / (4.0f * c));
    return diffuse + spec;
}

/* pbrt-v3's sampling: half the time the cosine lobe, half the microfacet normal. */
ALWAYS_INLINE float3 substrate_sample(Material m, float3 wo, float3 u, float3 *wi, float *pdf,
                                      int *flags)
{
    float3 w;
    if (u.z < 0.5f) {
        float p;
        w = sample_cosine_local(u.xy, &p);
    } else {
        bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
        float3 h = mf_sample_m(wo, m.ax, m.ay, bk, u.xy);
        float c = dot3(wo, h);
        w = (2.0f * c) * h - wo;
        if (!(c > 0.0f))
            w.z = 0.0f;
    }
    *wi = w;
    if (!(w.z > 0.0f))
        return (float3)(0.0f);
    float p;
    float3 f = substrate_eval(m, wo, w, &p);
    if (!(p > 0.0f))
        return (float3)(0.0f);
    *pdf = p;
    *flags = BSDF_GLOSSY | BSDF_REFLECTION;
    return f * (w.z / p);
}
#endif

#if MAT_ROUGH_DIELECTRIC
/* Rough dielectric (Walter et al. 2007: pbrt-v4 DielectricBxDF, pbrt-v3 rough glass, Mitsuba 3
 * roughdielectric), wo on the upper side (callers mirror both directions), etap the index
 * beyond the surface relative to wo's side. Half vector h = unit(wo + wi) in reflection,
 * unit(wo + etap wi) in transmission, turned up; facets whose back either direction sees
 * are excluded. Reflection F D G / (4 cos_o cos_i); transmission (1 - F) D G |wi.h| wo.h /
 * (cos_o |cos_i| (wi.h + wo.h / etap)^2) / etap^2 (radiance), G by mf_g; pdf: F or 1 - F
 * times the normal's pdf (mf_pdf_m) over dh/dwi. */
ALWAYS_INLINE float3 rough_dielectric_eval(Material m, float3 wo, float3 wi, float etap,
                                           float *pdf)
{
    bool refl = wi.z > 0.0f, bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
    float3 h = unit3(refl ? wo + wi : wo + etap * wi);
    h = h.z < 0.0f ? -h : h;
    float co = dot3(wo, h), ci = dot3(wi, h);
    if (!(h.z > 0.0f) || !(co > 0.0f) || !(refl ? ci > 0.0f : ci < 0.0f))
        return (float3)(0.0f);
    float ct;
    float fr = fresnel_dielectric(co, etap, &ct);
    float d = mf_d(h, m.ax, m.ay, bk);
    float g = mf_g(m.flags, mf_lambda(wo, m.ax, m.ay, bk), mf_lambda(wi, m.ax, m.ay, bk));
    float pm = mf_pdf_m(wo, h, m.ax, m.ay, bk);
    if (refl) {
        *pdf = fr * pm / (4.0f * co);
        return (float3)(fr * d * g / (4.0f * wo.z * wi.z));
    }
    float den = ci + co / etap;
    den *= den;
    *pdf = (1.0f - fr) * pm * -ci / den;
    return (float3)((1.0f - fr) * d * g * -ci * co / (wo.z * -wi.z * den * etap * etap));
}

/* Samples the rough dielectric for wo on the upper side: a visible (GGX) or D cos (Beckmann)
 * normal, then reflection with probability F, else refraction through it. */
ALWAYS_INLINE float3 rough_dielectric_sample(Material m, float3 wo, float etap, float3 u,
                                             float3 *wi, float *pdf, int *flags, int mode)
{
    bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
    float3 h = mf_sample_m(wo, m.ax, m.ay, bk, u.xy);
    float co = dot3(wo, h), ct;
    float fr = fresnel_dielectric(co, etap, &ct);
    bool refl = u.z < fr;
    float3 v = refl ? (2.0f * co) * h - wo : (co / etap - ct) * h - wo * (1.0f / etap);
    *wi = v;
    float p = 0.0f;
    float3 f = (co > 0.0f && (refl ? v.z > 0.0f : v.z < 0.0f))
                   ? rough_dielectric_eval(m, wo, v, etap, &p) : (float3)(0.0f);
    if (!(p > 0.0f))
        return (float3)(0.0f);
    *pdf = p;
    *flags = BSDF_GLOSSY | (refl ? BSDF_REFLECTION : BSDF_TRANSMISSION);
    /* importance (photons) carries no 1 / etap^2 */
    return f * (absf(v.z) / p * (!refl && mode == BSDF_IMPORTANCE ? etap * etap : 1.0f));
}
#endif

#if MAT_PLASTIC || MAT_ROUGHPLASTIC || MAT_UBER
/* Microfacet reflection off a dielectric of relative index eta (the plastics' and uber's
 * glossy lobes): F(wo.h) D G / (4 cos_o cos_i), G by mf_g with ``flags``, and the pdf of
 * choosing wi through the normal (mf_pdf_m over 4 wo.h) in *pdf_h; 0 where wo.h <= 0. */
ALWAYS_INLINE float dielectric_reflection(Material m, float3 wo, float3 wi, float eta,
                                          int flags, float *pdf_h)
{
    float3 h = unit3(wo + wi);
    float c = dot3(wo, h);
    *pdf_h = 0.0f;
    if (!(c > 0.0f))
        return 0.0f;
    bool bk = (flags & MAT_FLAG_BECKMANN) != 0;
    float ct;
    float fr = fresnel_dielectric(c, eta, &ct);
    float g = mf_g(flags, mf_lambda(wo, m.ax, m.ay, bk), mf_lambda(wi, m.ax, m.ay, bk));
    *pdf_h = mf_pdf_m(wo, h, m.ax, m.ay, bk) / (4.0f * c);
    return fr * mf_d(h, m.ax, m.ay, bk) * g / (4.0f * wo.z * wi.z);
}
#endif

#if MAT_PLASTIC
/* pbrt-v3 plastic: Lambertian Kd plus Ks times GGX reflection (height-correlated Smith) with
 * pbrt-v3's FresnelDielectric(1.5, 1), the reflectance of light leaving a 1.5 medium (the
 * index order pbrt-v3 passes: 1 past 41.8 degrees between wi and h). pbrt-v3 picks one of
 * the non-black lobes uniformly: probability of the glossy one. */
ALWAYS_INLINE float plastic_p_glossy(Material m)
{
    return max3(m.b) > 0.0f ? (max3(m.a) > 0.0f ? 0.5f : 1.0f) : 0.0f;
}

ALWAYS_INLINE float3 plastic_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    float pg = plastic_p_glossy(m);
    float3 f = m.a * INV_PI_F;
    *pdf = (1.0f - pg) * wi.z * INV_PI_F;
    if (pg > 0.0f) { /* (GGX, height-correlated: pbrt-v3's; no flag picks another) */
        float ph;
        f += m.b * dielectric_reflection(m, wo, wi, 1.0f / m.c.x, 0, &ph);
        *pdf += pg * ph;
    }
    return f;
}
#endif

#if MAT_ROUGHPLASTIC
/* Mitsuba 3's plastic and roughplastic: a dielectric coating (relative index c.x) over a
 * Lambertian base. Light refracts in with the coating's transmittance t(cos) (smooth: 1 - F;
 * rough: its table), bounces in the base, whose albedo the internal reflectance c.y scales
 * by 1 / (1 - c.y) (nonlinear: 1 / (1 - Kd c.y)), and leaves with t again and 1 / eta^2;
 * the coating reflects Ks F D G / (4 cos cos) (Smith G1 G1, as Mitsuba) or, smooth, a delta
 * lobe with F. Sampling: the coating with Mitsuba's probability ps below. */
ALWAYS_INLINE float coating_t(Material m, float c)
{
    if (m.flags & MAT_FLAG_SMOOTH) {
        float ct;
        return 1.0f - fresnel_dielectric(c, m.c.x, &ct);
    }
    float x = mn(mx(c, 0.0f), 1.0f) * (float)(4 * MAT_TABLE_ROWS - 1);
    int i = mni((int)x, 4 * MAT_TABLE_ROWS - 2);
    float f = x - (float)i;
    return m.table[i] + f * (m.table[i + 1] - m.table[i]);
}

ALWAYS_INLINE float coating_p_glossy(Material m, float t_o)
{
    float ps = (1.0f - t_o) * m.c.z, pd = t_o * (1.0f - m.c.z);
    return ps + pd > 0.0f ? ps / (ps + pd) : 0.0f;
}

ALWAYS_INLINE float3 roughplastic_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    float t_o = coating_t(m, wo.z), t_i = coating_t(m, wi.z);
    float ps = coating_p_glossy(m, t_o);
    float3 kd = m.a;
    float3 inner = (m.flags & MAT_FLAG_NONLINEAR) ? kd * m.c.y : (float3)(m.c.y);
    float3 f = kd / (1.0f - inner) * (t_o * t_i * INV_PI_F / (m.c.x * m.c.x));
    *pdf = (1.0f - ps) * wi.z * INV_PI_F;
    if (m.flags & MAT_FLAG_SMOOTH)
        return f;
    float ph; /* (Mitsuba's separable masking) */
    f += m.b * dielectric_reflection(m, wo, wi, m.c.x, m.flags | MAT_FLAG_SEPARABLE, &ph);
    *pdf += ps * ph;
    return f;
}
#endif

#if MAT_UBER
/* pbrt-v3 uber: with opacity op, a straight pass-through (1 - op) and, scaled by op, Kd
 * Lambertian, Ks GGX reflection (height-correlated G) with the Fresnel of a dielectric of
 * index eta (FresnelDielectric(1, eta)), Kr a mirror and Kt a refraction (pbrt-v3's
 * SpecularTransmission(Kt, 1, eta)) with that Fresnel, whose indices swap when wo is below.
 * Lobes are sampled by their mean albedo bounds; uber_probs gives them. */
typedef struct {
    float pass, diffuse, glossy, mirror, refract;
} UberProbs;

ALWAYS_INLINE float mean3(float3 a)
{
    return (a.x + a.y + a.z) * (1.0f / 3.0f);
}

ALWAYS_INLINE UberProbs uber_probs(Material m)
{
    float3 op = clamp01_3(m.b);
    UberProbs w = {mean3(1.0f - op), mean3(op * clamp01_3(m.a)), mean3(op * clamp01_3(m.c)),
                   mean3(op * clamp01_3(m.d.xyz)), mean3(op * clamp01_3(m.e.xyz))};
    float s = w.pass + w.diffuse + w.glossy + w.mirror + w.refract;
    if (!(s > 0.0f)) {
        UberProbs d = {0.0f, 1.0f, 0.0f, 0.0f, 0.0f};
        return d;
    }
    float k = 1.0f / s;
    UberProbs r = {w.pass * k, w.diffuse * k, w.glossy * k, w.mirror * k, w.refract * k};
    return r;
}

/* The non-delta lobes' f and the pdf of uber_sample choosing wi (wo, wi upper side). */
ALWAYS_INLINE float3 uber_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    UberProbs pr = uber_probs(m);
    float3 op = clamp01_3(m.b);
    float3 f = op * clamp01_3(m.a) * INV_PI_F;
    *pdf = pr.diffuse * wi.z * INV_PI_F;
    if (pr.glossy > 0.0f) { /* (GGX, height-correlated, as pbrt-v3) */
        float ph;
        f += op * clamp01_3(m.c) * dielectric_reflection(m, wo, wi, m.d.w, 0, &ph);
        *pdf += pr.glossy * ph;
    }
    return f;
}

/* uber's lobes for wo on the upper side (w; below: sgn = -1, the frame mirrored). */
ALWAYS_INLINE float3 uber_sample(Material m, float3 wo, float3 w, float sgn, float3 u,
                                 float3 *wi, float *pdf, int *flags, int mode)
{
    UberProbs pr = uber_probs(m);
    float3 op = clamp01_3(m.b);
    float uz = u.z;
    *wi = (float3)(0.0f, 0.0f, sgn);
    if (uz < pr.pass) {
        *wi = -wo; /* straight through: not mirrored */
        *flags = BSDF_SPECULAR | BSDF_TRANSMISSION | BSDF_STRAIGHT;
        return (1.0f - op) * (1.0f / pr.pass);
    }
    uz -= pr.pass;
    float eta = sgn > 0.0f ? m.d.w : 1.0f / m.d.w, ct;
    if (uz < pr.mirror + pr.refract) {
        float fr = fresnel_dielectric(w.z, eta, &ct);
        float3 v;
        float3 r;
        if (uz < pr.mirror) {
            v = reflect_z(w);
            r = op * clamp01_3(m.d.xyz) * (fr / pr.mirror);
            *flags = BSDF_SPECULAR | BSDF_REFLECTION;
        } else {
            if (!(fr < 1.0f))
                return (float3)(0.0f); /* total internal reflection: Kt is black */
            v = (float3)(-w.x / eta, -w.y / eta, -ct);
            r = op * clamp01_3(m.e.xyz) *
                ((1.0f - fr) / pr.refract * (mode == BSDF_RADIANCE ? 1.0f / (eta * eta) : 1.0f));
            *flags = BSDF_SPECULAR | BSDF_TRANSMISSION;
        }
        *wi = (float3)(v.x, v.y, v.z * sgn);
        return r;
    }
    uz -= pr.mirror + pr.refract;
    bool glossy = uz >= pr.diffuse;
    float3 v;
    if (glossy) {
        float3 h = sample_ggx_visible(w, m.ax, m.ay, u.xy);
        v = (2.0f * dot3(w, h)) * h - w;
    } else {
        float pc;
        v = sample_cosine_local(u.xy, &pc);
    }
    float p = 0.0f;
    float3 f = v.z > 0.0f ? uber_eval(m, w, v, &p) : (float3)(0.0f);
    *wi = (float3)(v.x, v.y, v.z * sgn);
    if (!(p > 0.0f))
        return (float3)(0.0f);
    *pdf = p;
    *flags = (glossy ? BSDF_GLOSSY : BSDF_DIFFUSE) | BSDF_REFLECTION;
    return f * (v.z / p);
}
#endif

#if MAT_PASS_THROUGH
/* Does light pass straight through this kind in part (a shadow ray goes on through it)? */
ALWAYS_INLINE bool bsdf_passes(int kind)
{
    return kind == MAT_KIND_UBER;
}

/* The fraction of light that passes straight through a bsdf_passes material. */
ALWAYS_INLINE float3 bsdf_pass_through(Material m)
{
    return 1.0f - clamp01_3(m.b);
}
#endif

#if MAT_PLASTIC || MAT_ROUGHPLASTIC
/* Both plastics on the upper side: the glossy (or delta) lobe with its probability, else
 * the cosine lobe; the weight from eval's f and pdf (the delta lobe's: Ks F / ps). */
ALWAYS_INLINE float3 plastics_sample(Material m, float3 wo, float3 u, float3 *wi, float *pdf,
                                     int *flags)
{
    float pg = 0.0f;
#if MAT_ROUGHPLASTIC
    if (m.kind == MAT_KIND_ROUGHPLASTIC) {
        pg = coating_p_glossy(m, coating_t(m, wo.z));
        if ((m.flags & MAT_FLAG_SMOOTH) && u.z < pg) {
            *wi = reflect_z(wo);
            *flags = BSDF_SPECULAR | BSDF_REFLECTION;
            return m.b * ((1.0f - coating_t(m, wo.z)) / pg);
        }
    }
#endif
#if MAT_PLASTIC
    if (m.kind == MAT_KIND_PLASTIC)
        pg = plastic_p_glossy(m);
#endif
    float3 w;
    if (u.z < pg) {
        bool bk = (m.flags & MAT_FLAG_BECKMANN) != 0;
        float3 h = mf_sample_m(wo, m.ax, m.ay, bk, u.xy);
        float c = dot3(wo, h);
        w = (2.0f * c) * h - wo;
        if (!(c > 0.0f))
            w.z = 0.0f;
    } else {
        float p;
        w = sample_cosine_local(u.xy, &p);
    }
    *wi = w;
    if (!(w.z > 0.0f))
        return (float3)(0.0f);
    float p = 0.0f;
    float3 f = (float3)(0.0f);
#if MAT_PLASTIC
    if (m.kind == MAT_KIND_PLASTIC)
        f = plastic_eval(m, wo, w, &p);
#endif
#if MAT_ROUGHPLASTIC
    if (m.kind == MAT_KIND_ROUGHPLASTIC)
        f = roughplastic_eval(m, wo, w, &p);
#endif
    if (!(p > 0.0f))
        return (float3)(0.0f);
    *pdf = p;
    *flags = (pg > 0.0f ? BSDF_GLOSSY : BSDF_DIFFUSE) | BSDF_REFLECTION;
    return f * (w.z / p);
}
#endif

#if MAT_COATED
#include "render/layered.h"
#endif

/* ---- the interface --------------------------------------------------------------------- */

/* f(wo, wi) (no cosine) and the solid-angle pdf of bsdf_sample choosing wi; 0 and pdf 0 for
 * delta-only kinds, opposite sides of a reflecting kind, and a one-sided material's back. */
ALWAYS_INLINE float3 bsdf_eval(Material m, float3 wo, float3 wi, float *pdf)
{
    *pdf = 0.0f;
    float3 zero = (float3)(0.0f);
#if MAT_ROUGH_DIELECTRIC
    if (m.kind == MAT_KIND_DIELECTRIC && m.ax > 0.0f && wo.z != 0.0f) {
        float etap = wo.z > 0.0f ? m.b.x : 1.0f / m.b.x;
        float sg = wo.z > 0.0f ? 1.0f : -1.0f;
        return rough_dielectric_eval(m, (float3)(wo.x, wo.y, sg * wo.z),
                                     (float3)(wi.x, wi.y, sg * wi.z), etap, pdf);
    }
#endif
    if (m.kind == MAT_KIND_DIELECTRIC || m.kind == MAT_KIND_MIRROR)
        return zero;
#if MAT_COATED
    if (m.kind == MAT_KIND_COATEDDIFFUSE || m.kind == MAT_KIND_COATEDCONDUCTOR) {
        *pdf = coated_pdf(m, wo, wi); /* (two-sided, as pbrt-v4's) */
        return coated_f(m, wo, wi, BSDF_RADIANCE);
    }
#endif
    if (!(wo.z * wi.z > 0.0f))
        return zero;
    if ((m.flags & MAT_FLAG_TWOSIDED) == 0 && !(wo.z > 0.0f))
        return zero;
    if (wo.z < 0.0f) {
        wo.z = -wo.z;
        wi.z = -wi.z;
    }
#if MAT_DIFFUSE
    if (m.kind == MAT_KIND_DIFFUSE) {
        *pdf = wi.z * INV_PI_F;
        return m.a * INV_PI_F;
    }
#endif
#if MAT_CONDUCTOR
    if (m.kind == MAT_KIND_CONDUCTOR) {
        if (m.flags & MAT_FLAG_SMOOTH)
            return zero;
        return conductor_eval(m, wo, wi, pdf);
    }
#endif
#if MAT_SUBSTRATE
    if (m.kind == MAT_KIND_SUBSTRATE)
        return substrate_eval(m, wo, wi, pdf);
#endif
#if MAT_UBER
    if (m.kind == MAT_KIND_UBER)
        return uber_eval(m, wo, wi, pdf);
#endif
#if MAT_PLASTIC
    if (m.kind == MAT_KIND_PLASTIC)
        return plastic_eval(m, wo, wi, pdf);
#endif
#if MAT_ROUGHPLASTIC
    if (m.kind == MAT_KIND_ROUGHPLASTIC)
        return roughplastic_eval(m, wo, wi, pdf);
#endif
    return zero;
}

/* Samples wi for wo with uniforms u; returns f |cos wi| / pdf, sets *pdf (solid angle, or 0
 * for a delta lobe) and *flags (BSDF_*; 0 when the sample failed: weight 0). mode:
 * BSDF_RADIANCE for camera paths, BSDF_IMPORTANCE for photons. */
ALWAYS_INLINE float3 bsdf_sample(Material m, float3 wo, float3 u, float3 *wi, float *pdf,
                                 int *flags, int mode)
{
    float3 zero = (float3)(0.0f);
    *pdf = 0.0f;
    *flags = 0;
    *wi = (float3)(0.0f, 0.0f, 1.0f);
#if MAT_DIELECTRIC
    if (m.kind == MAT_KIND_DIELECTRIC) {
        /* smooth dielectric (pbrt-v3 FresnelSpecular, Mitsuba 3 dielectric) */
        bool entering = wo.z > 0.0f;
        float eta = entering ? m.b.x : 1.0f / m.b.x;
#if MAT_ROUGH_DIELECTRIC
        if (m.ax > 0.0f) {
            float sg = entering ? 1.0f : -1.0f;
            float3 r = rough_dielectric_sample(m, (float3)(wo.x, wo.y, sg * wo.z), eta, u, wi,
                                               pdf, flags, mode);
            wi->z *= sg;
            return r;
        }
#endif
        float cos_t;
        float fr = fresnel_dielectric(absf(wo.z), eta, &cos_t);
#if MAT_THIN_DIELECTRIC
        if (m.flags & MAT_FLAG_THIN) { /* a sheet: reflections inside it sum to R + T^2 R /
                                        * (1 - R^2); the rest leaves it parallel to wo */
            fr = fr < 1.0f ? fr + (1.0f - fr) * (1.0f - fr) * fr / (1.0f - fr * fr) : 1.0f;
            *wi = u.z < fr ? reflect_z(wo) : -wo;
            *flags = BSDF_SPECULAR | (u.z < fr ? BSDF_REFLECTION : BSDF_TRANSMISSION);
            return (float3)(1.0f);
        }
#endif
        if (u.z < fr) {
            *wi = reflect_z(wo);
            *flags = BSDF_SPECULAR | BSDF_REFLECTION;
            return (float3)(1.0f);
        }
        float inv = 1.0f / eta;
        float nz = entering ? -cos_t : cos_t; /* the refracted direction's z */
        *wi = (float3)(-wo.x * inv, -wo.y * inv, nz);
        *flags = BSDF_SPECULAR | BSDF_TRANSMISSION;
        return (float3)(mode == BSDF_RADIANCE ? inv * inv : 1.0f);
    }
#endif
#if MAT_COATED
    if (m.kind == MAT_KIND_COATEDDIFFUSE || m.kind == MAT_KIND_COATEDCONDUCTOR)
        return coated_sample(m, wo, u, wi, pdf, flags, mode);
#endif
    if ((m.flags & MAT_FLAG_TWOSIDED) == 0 && !(wo.z > 0.0f))
        return zero;
    if (wo.z == 0.0f)
        return zero;
    float sgn = wo.z < 0.0f ? -1.0f : 1.0f;
    float3 w = (float3)(wo.x, wo.y, absf(wo.z)); /* wo on the upper side */
    float3 r = zero;
    float3 v = (float3)(0.0f, 0.0f, 1.0f);
#if MAT_DIFFUSE
    if (m.kind == MAT_KIND_DIFFUSE) {
        v = sample_cosine_local(u.xy, pdf);
        if (*pdf > 0.0f) {
            r = m.a;
            *flags = BSDF_DIFFUSE | BSDF_REFLECTION;
        }
    }
#endif
#if MAT_MIRROR
    if (m.kind == MAT_KIND_MIRROR) {
        v = reflect_z(w);
        r = m.a;
        *flags = BSDF_SPECULAR | BSDF_REFLECTION;
    }
#endif
#if MAT_CONDUCTOR
    if (m.kind == MAT_KIND_CONDUCTOR) {
        if (m.flags & MAT_FLAG_SMOOTH) {
            v = reflect_z(w);
            r = m.a * fresnel_conductor(w.z, m.b, m.c);
            *flags = BSDF_SPECULAR | BSDF_REFLECTION;
        } else {
            r = conductor_sample(m, w, u.xy, &v, pdf);
            *flags = max3(r) > 0.0f ? BSDF_GLOSSY | BSDF_REFLECTION : 0;
            if (*flags == 0)
                *pdf = 0.0f;
        }
    }
#endif
#if MAT_SUBSTRATE
    if (m.kind == MAT_KIND_SUBSTRATE)
        r = substrate_sample(m, w, u, &v, pdf, flags);
#endif
#if MAT_PLASTIC || MAT_ROUGHPLASTIC
    if (m.kind == MAT_KIND_PLASTIC || m.kind == MAT_KIND_ROUGHPLASTIC)
        r = plastics_sample(m, w, u, &v, pdf, flags);
#endif
#if MAT_UBER
    if (m.kind == MAT_KIND_UBER) /* (sets the side itself: its pass-through is not mirrored) */
        return uber_sample(m, wo, w, sgn, u, wi, pdf, flags, mode);
#endif
    v.z *= sgn;
    *wi = v;
    return r;
}

/* (eta_t / eta_i)^2 of a sampled refraction that bends the ray (pbrt-v4's BSDFSample eta,
 * squared), else 1: the factor the path's eta_scale takes on for Russian roulette. */
ALWAYS_INLINE float bsdf_eta2(Material m, float3 wo, int flags)
{
    if (!(flags & BSDF_TRANSMISSION) || (flags & BSDF_STRAIGHT))
        return 1.0f;
    float eta = 1.0f;
#if MAT_DIELECTRIC
    if (m.kind == MAT_KIND_DIELECTRIC
#if MAT_THIN_DIELECTRIC
        && !(m.flags & MAT_FLAG_THIN) /* a sheet: the light leaves into the same medium */
#endif
        )
        eta = m.b.x;
#endif
#if MAT_UBER
    if (m.kind == MAT_KIND_UBER)
        eta = m.d.w;
#endif
    eta = wo.z > 0.0f ? eta : 1.0f / eta;
    return eta * eta;
}

#endif

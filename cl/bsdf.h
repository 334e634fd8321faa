/* bsdf.h - the BSDFs a scene may use, each compiled in only when the scene needs it
 * (-DMAT_<KIND>=1 from clcache/materials.py).
 *
 * A material is one float4 per slot: (rgb parameters, kind id). Directions are unit vectors;
 * ns is the shading normal already turned to the side of wo. bsdf_sample returns the weight
 * f * |cos| / pdf directly, so a caller never divides by a pdf that the sampler produced. */
#ifndef CLCACHE_BSDF_H
#define CLCACHE_BSDF_H
#include "sampling.h"

#define MAT_KIND_DIFFUSE 0

/* Is this a surface at which the ambient light cache may be read (issue: diffuse only)? */
ALWAYS_INLINE bool bsdf_is_diffuse(int kind)
{
    return kind == MAT_KIND_DIFFUSE;
}

ALWAYS_INLINE float3 bsdf_eval(int kind, float4 m, float3 ns, float3 wo, float3 wi, float *pdf)
{
    float c = dot3(ns, wi);
    *pdf = 0.0f;
#if MAT_DIFFUSE
    if (kind == MAT_KIND_DIFFUSE) {
        if (c <= 0.0f)
            return (float3)(0.0f);
        *pdf = c * INV_PI_F;
        return m.xyz * INV_PI_F;
    }
#endif
    return (float3)(0.0f);
}

/* Samples wi; returns f*cos/pdf, sets *pdf (0 for a delta lobe: no MIS on the next hit). */
ALWAYS_INLINE float3 bsdf_sample(int kind, float4 m, float3 ns, float3 wo, float2 u, float3 *wi,
                          float *pdf)
{
#if MAT_DIFFUSE
    if (kind == MAT_KIND_DIFFUSE) {
        *wi = sample_cosine_hemisphere(ns, u, pdf);
        return *pdf > 0.0f ? m.xyz : (float3)(0.0f);
    }
#endif
    *pdf = 0.0f;
    *wi = ns;
    return (float3)(0.0f);
}

#endif

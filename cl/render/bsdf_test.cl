/* bsdf_test.cl - test kernels: bsdf.h and textures.h on the device for arrays of inputs
 * (tests/test_bsdf.py, tests/test_textures.py). Compiles under any subset of the MAT_* and
 * TEX_* defines. */
#include "render/bsdf.h"

/* Per item i: material ids[i] at uv[i], direction wo[i].xyz, uniforms u[i].xyz.
 * out_wi = (wi, pdf), out_w = (weight, flags), out_f = (f(wo, wi), eval pdf) at the sampled
 * wi. */
__kernel void sample_bsdf(int n, __global const float4 *materials,
                          __global const float4 *tex_records,
                          __global const tex_texel_t *texels, __global const int *ids,
                          __global const float2 *uv, __global const float4 *wo,
                          __global const float4 *u, int mode, __global float4 *out_wi,
                          __global float4 *out_w, __global float4 *out_f)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Material m = material_load(materials, ids[i], uv[i], tex_records, texels);
    float3 wi;
    float pdf;
    int flags;
    float3 w = bsdf_sample(m, wo[i].xyz, u[i].xyz, &wi, &pdf, &flags, mode);
    float pe;
    float3 f = bsdf_eval(m, wo[i].xyz, wi, &pe);
    out_wi[i] = (float4)(wi, pdf);
    out_w[i] = (float4)(w, (float)flags);
    out_f[i] = (float4)(f, pe);
}

/* out = (f(wo[i], wi[i]), pdf) */
__kernel void eval_bsdf(int n, __global const float4 *materials,
                        __global const float4 *tex_records, __global const tex_texel_t *texels,
                        __global const int *ids, __global const float2 *uv,
                        __global const float4 *wo, __global const float4 *wi,
                        __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Material m = material_load(materials, ids[i], uv[i], tex_records, texels);
    float pdf;
    float3 f = bsdf_eval(m, wo[i].xyz, wi[i].xyz, &pdf);
    out[i] = (float4)(f, pdf);
}

/* The loaded material (resolved slots) and the predicates. */
__kernel void load_material(int n, __global const float4 *materials,
                            __global const float4 *tex_records,
                            __global const tex_texel_t *texels, __global const int *ids,
                            __global const float2 *uv, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Material m = material_load(materials, ids[i], uv[i], tex_records, texels);
    out[4 * i] = (float4)((float)m.kind, (float)m.flags, m.ax, m.ay);
    out[4 * i + 1] = (float4)(m.a, (float)bsdf_is_diffuse(m.kind));
    out[4 * i + 2] = (float4)(m.b, (float)bsdf_is_delta(m));
    out[4 * i + 3] = (float4)(m.c, 0.0f);
}

/* in[i] = (cos_i, eta_or_eta.x, eta.y, eta.z), k[i] = (k, 0): out[i] = (F rgb, cos_t) */
__kernel void fresnel(int n, int conductor, __global const float4 *in,
                      __global const float4 *k, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    float4 a = in[i];
    float4 r = (float4)(0.0f);
#if MAT_DIELECTRIC
    if (!conductor) {
        float ct;
        float f = fresnel_dielectric(a.x, a.y, &ct);
        r = (float4)(f, f, f, ct);
    }
#endif
#if MAT_CONDUCTOR
    if (conductor)
        r = (float4)(fresnel_conductor(a.x, a.yzw, k[i].xyz), 0.0f);
#endif
    out[i] = r;
}

/* out[i] = texture tex_ids[i] at uv[i] */
__kernel void eval_texture(int n, __global const float4 *tex_records,
                           __global const tex_texel_t *texels, __global const int *tex_ids,
                           __global const float2 *uv, __global float4 *out)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    float3 v = (float3)(-1.0f);
#if TEX_ANY
    v = tex_eval(tex_records, texels, tex_ids[i], uv[i]);
#endif
    out[i] = (float4)(v, 0.0f);
}

/* Frames about n[i] (frame_make; frame_from_tangent with t[i] when t[i].w != 0):
 * out[3 i .. 3 i + 2] = (s, t, n) and v[i] in the frame, and back: out[3 i].w, ... unused */
__kernel void frames(int n, __global const float4 *nrm, __global const float4 *tan,
                     __global const float4 *v, __global float4 *out, __global float4 *out_v)
{
    int i = get_global_id(0);
    if (i >= n)
        return;
    Frame f = tan[i].w != 0.0f ? frame_from_tangent(nrm[i].xyz, tan[i].xyz)
                               : frame_make(nrm[i].xyz);
    out[3 * i] = (float4)(f.s, 0.0f);
    out[3 * i + 1] = (float4)(f.t, 0.0f);
    out[3 * i + 2] = (float4)(f.n, 0.0f);
    float3 l = frame_to_local(f, v[i].xyz);
    out_v[2 * i] = (float4)(l, 0.0f);
    out_v[2 * i + 1] = (float4)(frame_to_world(f, l), 0.0f);
}

/* out[i] = (cos, sin) of 2 pi u[i] */
__kernel void cos_sin(int n, __global const float *u, __global float2 *out)
{
    int i = get_global_id(0);
    if (i < n)
        out[i] = cos_sin_2pi(u[i]);
}

/* Which code the defines compiled in, one bit each (tests: a scene carries only its code). */
__kernel void compiled_code(__global int *out)
{
    int bits = 0;
#ifdef CLCACHE_BSDF_H
#if MAT_DIFFUSE
    bits |= 1 << 0;
#endif
#if MAT_DIELECTRIC
    bits |= 1 << 1;
#endif
#if MAT_MIRROR
    bits |= 1 << 2;
#endif
#if MAT_CONDUCTOR
    bits |= 1 << 3;
#endif
#if MAT_SUBSTRATE
    bits |= 1 << 4;
#endif
#if MAT_UBER
    bits |= 1 << 5;
#endif
#endif
#if TEX_IMAGE
    bits |= 1 << 8;
#endif
#if TEX_CHECKER
    bits |= 1 << 9;
#endif
#if TEX_ANY
    bits |= 1 << 10;
#endif
#if TEX_TEXELS_FLOAT
    bits |= 1 << 11;
#endif
    out[0] = bits;
}

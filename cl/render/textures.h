/* textures.h - the texture lookups a scene may use, each compiled in only when the scene
 * needs it (-DTEX_IMAGE=1, -DTEX_CHECKER=1 from clcache/render/textures.py;
 * -DTEX_TEXELS_FLOAT=1 when the texel buffer holds float4 rather than RGBA8).
 *
 * Constant textures never reach the device: clcache/render/materials.py folds them into the
 * material record. A material slot that is a texture holds the texture's index; the value is
 * the slot's rgb times tex_eval(...) at the hit's uv.
 *
 * Buffers (layout written once, in clcache/render/textures.py; offsets repeated here):
 *   tex_records: TEX_STRIDE float4 per texture
 *     [0] int4 bit patterns (as_int4): (kind | flags, first texel, width, height)
 *     [1] uv map (uscale, vscale, udelta, vdelta): s = uscale u + udelta, t = vscale v + vdelta
 *     [2] image: rgb scale; checkerboard: the tex1 value (even floor(s) + floor(t))
 *     [3] checkerboard: the tex2 value (odd)
 *   texels: every image, rows from the top of the image, one after another; RGBA8 (sRGB or
 *     linear per the record's TEX_FLAG_SRGB) or float4 (linear).
 *
 * Conventions (pbrt-v3's ImageTexture and Checkerboard2DTexture; the Mitsuba loader maps its
 * bitmap and checkerboard onto these): pbrt flips the image so that t = 0 is its bottom row,
 * and filters the texel grid at (s W - 1/2, t H - 1/2); with rows stored from the top, the
 * row coordinate is y = (1 - t) H - 1/2. Bilinear filtering of linear values, repeat wrap in
 * both directions. No MIP-mapping (pbrt-v3 would also resample to a power-of-two size and
 * filter by ray differentials). Checkerboard: tex1 where floor(s) + floor(t) is even. */
#ifndef CLCACHE_TEXTURES_H
#define CLCACHE_TEXTURES_H
#include "core/math.h"
#include "core/layouts.h" /* TEX_*: the texture records' layout (clcache/core/layouts.py) */

#if TEX_TEXELS_FLOAT
typedef float4 tex_texel_t;
#else
typedef uchar4 tex_texel_t;
#endif

#if TEX_IMAGE || TEX_CHECKER
#define TEX_ANY 1
#else
#define TEX_ANY 0
#endif

#if TEX_IMAGE
#if !TEX_TEXELS_FLOAT
/* The sRGB transfer function inverted at c / 255 (IEC 61966-2-1, as pbrt-v3's
 * InverseGammaCorrect); tests/test_textures.py checks it against numpy. */
__constant float SRGB_TO_LINEAR[256] = {
    0.0f, 3.03527e-04f, 6.07054e-04f, 9.10581e-04f, 0.001214108f, 0.001517635f,
    0.001821162f, 0.0021246888f, 0.002428216f, 0.0027317428f, 0.00303527f, 0.0033465358f,
    0.0036765074f, 0.004024717f, 0.004391442f, 0.0047769533f, 0.0051815165f, 0.0056053917f,
    0.006048833f, 0.0065120906f, 0.00699541f, 0.007499032f, 0.008023193f, 0.008568126f,
    0.009134059f, 0.009721218f, 0.010329823f, 0.010960094f, 0.011612245f, 0.012286488f,
    0.0129830325f, 0.013702083f, 0.014443844f, 0.015208514f, 0.015996294f, 0.016807375f,
    0.017641954f, 0.01850022f, 0.019382361f, 0.020288562f, 0.02121901f, 0.022173885f,
    0.023153367f, 0.024157632f, 0.02518686f, 0.026241222f, 0.027320892f, 0.02842604f,
    0.029556835f, 0.030713445f, 0.031896032f, 0.033104766f, 0.034339808f, 0.035601314f,
    0.03688945f, 0.038204372f, 0.039546236f, 0.0409152f, 0.04231141f, 0.04373503f,
    0.045186203f, 0.046665087f, 0.048171826f, 0.049706567f, 0.051269457f, 0.052860647f,
    0.054480277f, 0.05612849f, 0.05780543f, 0.059511237f, 0.061246052f, 0.063010015f,
    0.064803265f, 0.06662594f, 0.06847817f, 0.070360094f, 0.07227185f, 0.07421357f,
    0.07618538f, 0.07818742f, 0.08021982f, 0.08228271f, 0.08437621f, 0.08650046f,
    0.08865558f, 0.09084171f, 0.093058966f, 0.09530747f, 0.09758735f, 0.099898726f,
    0.10224173f, 0.104616486f, 0.107023105f, 0.10946171f, 0.11193243f, 0.114435375f,
    0.116970666f, 0.11953843f, 0.122138776f, 0.12477182f, 0.12743768f, 0.13013647f,
    0.13286832f, 0.13563333f, 0.13843161f, 0.14126329f, 0.14412847f, 0.14702727f,
    0.14995979f, 0.15292615f, 0.15592647f, 0.15896083f, 0.16202937f, 0.1651322f,
    0.1682694f, 0.17144111f, 0.1746474f, 0.17788842f, 0.18116425f, 0.18447499f,
    0.18782078f, 0.19120169f, 0.19461784f, 0.19806932f, 0.20155625f, 0.20507874f,
    0.20863687f, 0.21223076f, 0.2158605f, 0.2195262f, 0.22322796f, 0.22696587f,
    0.23074006f, 0.23455058f, 0.23839757f, 0.24228112f, 0.24620132f, 0.25015828f,
    0.2541521f, 0.25818285f, 0.26225066f, 0.2663556f, 0.2704978f, 0.2746773f,
    0.27889428f, 0.28314874f, 0.28744084f, 0.29177064f, 0.29613826f, 0.30054379f,
    0.3049873f, 0.30946892f, 0.31398872f, 0.31854677f, 0.3231432f, 0.3277781f,
    0.33245152f, 0.33716363f, 0.34191442f, 0.34670407f, 0.3515326f, 0.35640013f,
    0.3613068f, 0.3662526f, 0.3712377f, 0.37626213f, 0.38132602f, 0.38642943f,
    0.39157248f, 0.39675522f, 0.40197778f, 0.4072402f, 0.4125426f, 0.41788507f,
    0.42326766f, 0.4286905f, 0.43415365f, 0.43965718f, 0.4452012f, 0.4507858f,
    0.45641103f, 0.462077f, 0.4677838f, 0.47353148f, 0.47932017f, 0.48514995f,
    0.49102086f, 0.49693298f, 0.5028865f, 0.50888133f, 0.5149177f, 0.52099556f,
    0.5271151f, 0.5332764f, 0.5394795f, 0.54572445f, 0.55201143f, 0.5583404f,
    0.5647115f, 0.57112485f, 0.57758045f, 0.58407843f, 0.59061885f, 0.59720176f,
    0.60382736f, 0.61049557f, 0.6172066f, 0.6239604f, 0.63075715f, 0.63759685f,
    0.6444797f, 0.65140563f, 0.65837485f, 0.6653873f, 0.67244315f, 0.6795425f,
    0.6866853f, 0.69387174f, 0.7011019f, 0.70837575f, 0.7156935f, 0.7230551f,
    0.73046076f, 0.7379104f, 0.7454042f, 0.7529422f, 0.7605245f, 0.76815116f,
    0.7758222f, 0.7835378f, 0.7912979f, 0.7991027f, 0.80695224f, 0.8148466f,
    0.82278574f, 0.8307699f, 0.838799f, 0.8468732f, 0.8549926f, 0.8631572f,
    0.8713671f, 0.8796224f, 0.8879231f, 0.8962694f, 0.9046612f, 0.91309863f,
    0.92158186f, 0.9301109f, 0.9386857f, 0.9473065f, 0.9559733f, 0.9646863f,
    0.9734453f, 0.9822506f, 0.9911021f, 1.0f
};
#endif

ALWAYS_INLINE float3 tex_texel(__global const tex_texel_t *texels, int i, bool srgb)
{
#if TEX_TEXELS_FLOAT
    return texels[i].xyz;
#else
    uchar4 c = texels[i];
    if (srgb)
        return (float3)(SRGB_TO_LINEAR[c.x], SRGB_TO_LINEAR[c.y], SRGB_TO_LINEAR[c.z]);
    return (float3)((float)c.x, (float)c.y, (float)c.z) * (1.0f / 255.0f);
#endif
}

/* x (an integer-valued float) modulo n in [0, n); a NaN or rounding slip gives a valid index
 * rather than an out-of-bounds read. */
ALWAYS_INLINE int tex_wrap(float x, int n)
{
    float fn = (float)n;
    int i = (int)(x - fn * FLOOR(x / fn));
    if (i >= n)
        i -= n;
    return i >= 0 && i < n ? i : 0;
}

/* Bilinear lookup at texture coordinates st of the image whose record header is h. */
ALWAYS_INLINE float3 tex_image(__global const tex_texel_t *texels, int4 h, float2 st)
{
    int w = h.z, ht = h.w;
    float x = FMA(st.x, (float)w, -0.5f);
    float y = FMA(1.0f - st.y, (float)ht, -0.5f);
    float x0 = FLOOR(x), y0 = FLOOR(y);
    float fx = x - x0, fy = y - y0;
    int ix0 = tex_wrap(x0, w), iy0 = tex_wrap(y0, ht);
    int ix1 = ix0 + 1 == w ? 0 : ix0 + 1;
    int iy1 = iy0 + 1 == ht ? 0 : iy0 + 1;
    bool srgb = (h.x & TEX_FLAG_SRGB) != 0;
    int r0 = h.y + iy0 * w, r1 = h.y + iy1 * w;
    float3 t00 = tex_texel(texels, r0 + ix0, srgb), t01 = tex_texel(texels, r0 + ix1, srgb);
    float3 t10 = tex_texel(texels, r1 + ix0, srgb), t11 = tex_texel(texels, r1 + ix1, srgb);
    float3 top = t00 + fx * (t01 - t00), bottom = t10 + fx * (t11 - t10);
    return top + fy * (bottom - top);
}
#endif /* TEX_IMAGE */

#if TEX_ANY
/* The value of texture id at surface uv. */
ALWAYS_INLINE float3 tex_eval(__global const float4 *tex_records,
                              __global const tex_texel_t *texels, int id, float2 uv)
{
    __global const float4 *r = tex_records + TEX_STRIDE * id;
    int4 h = as_int4(r[0]);
    float4 map = r[1];
    float2 st = (float2)(FMA(map.x, uv.x, map.z), FMA(map.y, uv.y, map.w));
    int kind = h.x & TEX_KIND_MASK;
#if TEX_CHECKER
    if (kind == TEX_KIND_CHECKER) {
        int parity = ((int)FLOOR(st.x) + (int)FLOOR(st.y)) & 1;
        return parity == 0 ? r[2].xyz : r[3].xyz;
    }
#endif
#if TEX_IMAGE
    if (kind == TEX_KIND_IMAGE)
        return tex_image(texels, h, st) * r[2].xyz;
#endif
    return (float3)(0.0f);
}
#endif /* TEX_ANY */

#endif

/* surface.h - what the renderer and the photon pass know about a ray's hit point: position,
 * geometric and shading normals, uv, shading frame and the material with its textures
 * resolved. Shared by both kernels (wavefront.cl, photons.cl), in steps (surface_geometry,
 * surface_material, the frame) so a vertex computes only what it uses.
 *
 * Per-slot vertex attributes exist only for scenes that have them (uploaded by
 * clcache/render/device_scene.py):
 *   HAS_UV:      tri_uv, 2 float4 per slot: (u0, v0, u1, v1), (u2, v2, 0, 0)
 *   HAS_NORMALS: tri_n, 3 float4 per slot (world-space vertex normals; a zero normal means
 *                "none": the geometric normal is used, as for a zero-length interpolation)
 * Orientation follows pbrt: with shading normals, the geometric normal is turned to their
 * side (so one-sided emitters emit where the normals point). */
#ifndef CLCACHE_SURFACE_H
#define CLCACHE_SURFACE_H
#include "render/bsdf.h"
#include "accel/geometry.h"

typedef struct {
    float3 p, ng, ns;
    float2 uv;
    Frame frame;
    Material m;
} Surface;

/* The scene's buffers (tris: the triangle planes of geometry.h), as the kernels take them:
 * SCENE_PARAMS, initialised from SCENE_NAMES (clcache/core/layouts.py). */
typedef struct {
    SCENE_FIELDS
} SceneData;

/* A hit's position p and normals ng, ns, and the triangle's edges: all a path's last vertex
 * or a photon's last hit needs. False for a degenerate triangle (no normal), which the
 * watertight test cannot hit. */
ALWAYS_INLINE bool surface_geometry(const SceneData *sd, int slot, float2 bary, Surface *s,
                                    float3 *e1, float3 *e2)
{
    float3 v0 = tri_vertex(sd->tris, slot, 0), v1 = tri_vertex(sd->tris, slot, 1),
           v2 = tri_vertex(sd->tris, slot, 2);
    float b0 = 1.0f - bary.x - bary.y;
    s->p = b0 * v0 + bary.x * v1 + bary.y * v2;
    *e1 = v1 - v0;
    *e2 = v2 - v0;
    float3 ng = unit3(cross3(*e1, *e2));
    if (!(dot3(ng, ng) > 0.0f))
        return false;
    float3 ns = ng;
#if HAS_NORMALS
    float3 n = b0 * sd->tri_n[3 * slot].xyz + bary.x * sd->tri_n[3 * slot + 1].xyz +
               bary.y * sd->tri_n[3 * slot + 2].xyz;
    n = unit3(n);
    if (dot3(n, n) > 0.0f) {
        ns = n;
        if (dot3(ng, ns) < 0.0f)
            ng = -ng;
    }
#endif
    s->ng = ng;
    s->ns = ns;
    return true;
}

#if MAT_BUMP || MAT_NORMALMAP
ALWAYS_INLINE float luminance3(float3 c)
{
    return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z;
}

/* The shading normal a bump or normal map gives (MAT_FLAG_BUMP / MAT_FLAG_NORMALMAP, slot
 * MAT_SLOT_BUMP), turned to the geometric normal's side (as pbrt and Mitsuba do).
 *   normal map (pbrt-v4, Mitsuba): rgb = 2 n - 1 in the frame (s, n x s, n), s = dp/du made
 *     tangent;
 *   bump map: the height d (luminance x scale) by differences at du = dv = 5e-4 (pbrt's step
 *     without ray differentials; Mitsuba's analytic gradient of its bilinear lookup agrees
 *     within a texel), n' = (a + n dd/du) x (b + n dd/dv) with (a, b) = pbrt's dp/du, dp/dv
 *     (unit tangents where the mesh has shading normals, as pbrt-v3's triangle gives them) or
 *     Mitsuba's (dp/du, dp/dv made tangent: MAT_FLAG_BUMP_PROJECT); pbrt's d dn/du term,
 *     which needs the normals' derivatives, is left out. */
ALWAYS_INLINE void surface_perturb(const SceneData *sd, int slot_id, int mid, Surface *s,
                                   float3 dpdu, float3 dpdv)
{
    __global const float4 *p = sd->materials + MAT_STRIDE * mid;
    int flags = (int)p[MAT_SLOT_HEADER].y;
    float4 slot = p[MAT_SLOT_BUMP];
    int t = (int)slot.w;
    if (t < 0 || !(flags & (MAT_FLAG_BUMP | MAT_FLAG_NORMALMAP)))
        return;
    float3 n = s->ns;
    float3 su = unit3(dpdu - n * dot3(n, dpdu));
    if (!(dot3(su, su) > 0.5f)) {
        float3 tv;
        onb(n, &su, &tv);
    }
    float3 ns;
    if (flags & MAT_FLAG_NORMALMAP) {
        float3 c = 2.0f * tex_eval(sd->tex_records, sd->texels, t, s->uv) - 1.0f;
        ns = c.x * su + c.y * cross3(n, su) + c.z * n;
    } else {
        const float du = 5e-4f;
        float d0 = luminance3(tex_eval(sd->tex_records, sd->texels, t, s->uv));
        float d1 = luminance3(tex_eval(sd->tex_records, sd->texels, t,
                                       s->uv + (float2)(du, 0.0f)));
        float d2 = luminance3(tex_eval(sd->tex_records, sd->texels, t,
                                       s->uv + (float2)(0.0f, du)));
        /* heights are scene lengths, dp/du device ones: slot.y converts */
        float3 a = dpdu, b = dpdv;
        float g = slot.x * slot.y / du;
        if (flags & MAT_FLAG_BUMP_PROJECT) {
            a = dpdu - n * dot3(n, dpdu);
            b = dpdv - n * dot3(n, dpdv);
        }
#if HAS_NORMALS
        else if (dot3(sd->tri_n[3 * slot_id].xyz, sd->tri_n[3 * slot_id].xyz) > 0.0f) {
            a = su; /* pbrt-v3's shading frame of a mesh with normals: unit tangents, with */
            b = cross3(n, su); /* the height's derivative as it is (pbrt mixes the units) */
            g = slot.x / du;
        }
#endif
        ns = cross3(a + n * (g * (d1 - d0)), b + n * (g * (d2 - d0)));
    }
    ns = unit3(ns);
    if (!(dot3(ns, ns) > 0.5f))
        return;
    s->ns = dot3(ns, s->ng) < 0.0f ? -ns : ns;
}
#endif

/* uv and the material after surface_geometry; returns dp/du for the shading frame
 * (surface_frame), which a path ending at the cache (wavefront.cl) does without. */
ALWAYS_INLINE float3 surface_material(const SceneData *sd, int slot, float2 bary, Surface *s,
                                      float3 e1, float3 e2)
{
    float3 dpdu = e1, dpdv = e2;
    s->uv = (float2)(0.0f);
#if HAS_UV
    float b0 = 1.0f - bary.x - bary.y;
    float4 ua = sd->tri_uv[2 * slot], ub = sd->tri_uv[2 * slot + 1];
    float2 uv0 = ua.xy, uv1 = ua.zw, uv2 = ub.xy;
    s->uv = b0 * uv0 + bary.x * uv1 + bary.y * uv2;
    float2 d1 = uv1 - uv0, d2 = uv2 - uv0;
    float det = d1.x * d2.y - d1.y * d2.x;
    if (det != 0.0f) {
        dpdu = (d2.y * e1 - d1.y * e2) * (1.0f / det);
        dpdv = (d1.x * e2 - d2.x * e1) * (1.0f / det);
    }
#endif
    int mid = sd->tri_info[slot].x;
    s->m = material_load(sd->materials, mid, s->uv, sd->tex_records, sd->texels);
#if MAT_BUMP || MAT_NORMALMAP
    surface_perturb(sd, slot, mid, s, dpdu, dpdv);
#endif
    return dpdu;
}

/* The shading frame about ns: its tangent along dp/du where an anisotropic lobe needs it
 * (MAT_ANISOTROPIC; pbrt's convention, alpha_u along dp/du), else frame_make's, which no
 * isotropic lobe can tell apart (no projection, square root or division: docs/PERF.md:
 * Render). */
ALWAYS_INLINE Frame surface_frame(float3 ns, float3 dpdu)
{
#if MAT_ANISOTROPIC
    return frame_from_tangent(ns, dpdu);
#else
    return frame_make(ns);
#endif
}

#endif

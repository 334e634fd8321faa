/* geometry.h - rays, the triangle planes, the watertight triangle test (four triangles against
 * one ray, or one triangle against a packet of eight rays) and robust ray offsets; the slab
 * test of the 8-wide nodes is in traverse.h. Host: clcache/accel/accel.py lays out the
 * planes (triangle_planes) and the ray rows.
 *
 * Precision policy (float32 on the device):
 * - Triangles are tested with the watertight algorithm of Woop, Benthin & Wald (2013), as in
 *   pbrt-v4: vertices are translated to the ray origin, permuted so the dominant direction axis
 *   is z and sheared; edge functions use an FMA difference of products. Rays through shared
 *   edges or vertices cannot slip between triangles.
 * - Box tests use a reciprocal direction whose zero components (of either sign) are clamped
 *   to a tiny magnitude with the sign kept, so 0 * inf never makes a NaN and each axis's near
 *   plane follows from the sign alone; the far distance is widened by 2*gamma(3) so flat
 *   boxes are hit.
 * - New rays leave a surface from a point offset along the geometric normal by a distance
 *   relative to the point's own coordinates (256 ulps, Waechter & Binder 2019), and by a
 *   fraction of the scene size near the origin, so the offset scales with the scene: a scene
 *   scaled by 1e-4 or 1e6 self-intersects no more than at scale 1.
 * - Denormals are flushed (-cl-denorms-are-zero, clcache/core/device.py): integer fields
 *   kept in float buffers (node references and counts, the planes' stride) read as
 *   denormals.
 * - Divisions: 1/d.z in the shear is safe because |d.z| is the largest component of a
 *   non-zero direction; 1/det is taken with zero determinants replaced by 1 (those lanes are
 *   rejected as misses). */
#ifndef CLCACHE_GEOMETRY_H
#define CLCACHE_GEOMETRY_H
#include "core/math.h"
#include "core/layouts.h" /* TRI_HEADER, NODE_ROWS (clcache/core/layouts.py) */

#define GAMMA3 (3.0f * 0x1p-24f / (1.0f - 3.0f * 0x1p-24f))

typedef struct {
    float3 o, d, inv_d;
    float3 ds;   /* permuted, sheared direction for the watertight test */
    int kz;      /* axis of the largest |d| component */
} Ray;

/* v with axis kz last, cyclically. Vector-mask selects: a ray's dominant axis is random, so
 * scalar selects mispredict (docs/PERF.md: Traversal). */
ALWAYS_INLINE float3 permute_kz(float3 v, int kz)
{
    int3 c0 = (int3)(-(kz == 0)), c1 = (int3)(-(kz == 1));
    return c0 ? v.yzx : (c1 ? v.zxy : v);
}

ALWAYS_INLINE int dominant_axis(float3 a)
{
    int xy = a.x > a.y, xz = a.x > a.z, yz = a.y > a.z;
    return 2 - 2 * (xy & xz) - ((xy ^ 1) & yz);
}

ALWAYS_INLINE Ray make_ray(float3 o, float3 d)
{
    Ray r;
    r.o = o;
    r.d = d;
    /* |d| below 1e-30 becomes 1e-30 with d's sign bit (-0 stays negative), all four lanes
     * in one select and one vector division */
    int4 bits = as_int4((float4)(d, 1.0f));
    float4 a = as_float4(bits & 0x7fffffff);
    float4 tiny = as_float4((bits & (int)0x80000000) | as_int(1e-30f));
    r.inv_d = (1.0f / (a < 1e-30f ? tiny : as_float4(bits))).xyz;
    r.kz = dominant_axis(a.xyz);
    float3 dp = permute_kz(d, r.kz);
    /* ds = (Sx, Sy, Sz): shear coefficients; 1 / dp.z is inv_d's lane kz (|d_kz| is the
     * largest component, never clamped unless all three are below 1e-30) */
    float rz = permute_kz(r.inv_d, r.kz).z;
    r.ds = (float3)(-dp.x * rz, -dp.y * rz, rz);
    return r;
}

/* Triangles as structure-of-arrays planes, so one leaf's (<= 4) triangles load as float4s:
 * tris[0] = as_float(np), planes from tris + TRI_HEADER: plane 3 * vertex + axis holds that coordinate
 * of every slot, np floats apart (np >= slots + 3, so a 4-wide load past the last slot stays
 * inside the buffer). TriPlanes points at the planes of the ray's permuted axes. */
typedef struct {
    __global const float *x, *y, *z; /* vertex 0's planes for the ray's kx, ky, kz axes */
    int vstride;                     /* floats from one vertex's planes to the next's */
    float3 o;                        /* the ray origin, permuted the same way */
} TriPlanes;

ALWAYS_INLINE TriPlanes tri_planes(__global const float *tris, const Ray *r)
{
    int np = as_int(tris[0]);
    __global const float *base = tris + TRI_HEADER;
    int kx = r->kz == 2 ? 0 : r->kz + 1, ky = r->kz == 0 ? 2 : r->kz - 1;
    TriPlanes tp = {base + kx * np, base + ky * np, base + r->kz * np, 3 * np,
                    permute_kz(r->o, r->kz)};
    return tp;
}

/* Vertex v (0-2) of a slot, for shading and light sampling. */
ALWAYS_INLINE float3 tri_vertex(__global const float *tris, int slot, int v)
{
    int np = as_int(tris[0]);
    __global const float *p = tris + TRI_HEADER + 3 * v * np + slot;
    return (float3)(p[0], p[np], p[2 * np]);
}

/* a*b - c*d to within an ulp (Kahan's FMA trick), four or eight lanes at once. */
ALWAYS_INLINE float4 diff_of_products4(float4 a, float4 b, float4 c, float4 d)
{
    float4 cd = c * d;
    return FMA4(a, b, -cd) + FMA4(-c, d, cd);
}

ALWAYS_INLINE float8 diff_of_products8(float8 a, float8 b, float8 c, float8 d)
{
    float8 cd = c * d;
    return FMA8(a, b, -cd) + FMA8(-c, d, cd);
}

/* The watertight test's arithmetic on lanes of vector type V (mask type VI), one body for
 * tri_hit4 (lanes: four triangles, one ray) and tri_hit8 (lanes: eight rays, one triangle),
 * so a ray's hit t is the same either way. With the vertices p0x .. p2z in scope (translated
 * to the ray origin, permuted by its kz), it shears them by (sx, sy, sz) and declares the
 * edge functions e0, e1, e2 (DOP: diff_of_products of type V), det, inv = 1 / det (1 where
 * det is 0), t, and the mask ok of lanes inside the triangle with det != 0, 0 < t < tmax. */
#define WATERTIGHT(V, VI, DOP, sx, sy, sz, tmax)                                          \
    p0x += (sx) * p0z; p0y += (sy) * p0z;                                                 \
    p1x += (sx) * p1z; p1y += (sy) * p1z;                                                 \
    p2x += (sx) * p2z; p2y += (sy) * p2z;                                                 \
    V e0 = DOP(p1x, p2y, p1y, p2x), e1 = DOP(p2x, p0y, p2y, p0x),                         \
      e2 = DOP(p0x, p1y, p0y, p1x);                                                       \
    V det = e0 + e1 + e2;                                                                 \
    V inv = 1.0f / (det == 0.0f ? 1.0f : det);                                            \
    V t = (e0 * p0z + e1 * p1z + e2 * p2z) * (sz) * inv;                                  \
    VI ok = ((e0 >= 0.0f & e1 >= 0.0f & e2 >= 0.0f) | (e0 <= 0.0f & e1 <= 0.0f & e2 <= 0.0f)) & \
            (det != 0.0f) & (t > 0.0f) & (t < (tmax));

/* Watertight test of slots s .. s+count-1, one float4 lane per triangle (count >= 4: all
 * four lanes). Returns the lane of the closest hit with 0 < t < *tmax (the lowest lane on a
 * tie, as a loop over the slots would), setting *tmax and the barycentrics (b1, b2) of v1
 * and v2, or -1; with ``any``: 0 when some lane hits (nothing set), else -1. Whether a leaf
 * holds the new nearest hit is unpredictable, so the outputs are selected, not branched to;
 * so is which lane won, rather than a branch per lane and the barycentrics read back from a
 * stack array (docs/PERF.md: Traversal). */
ALWAYS_INLINE int tri_hit4(const Ray *r, const TriPlanes *tp, int s, int count, float *tmax,
                           float2 *bary, bool any)
{
    const int vs = tp->vstride;
    float4 p0x = LOAD4(tp->x + s) - tp->o.x, p0y = LOAD4(tp->y + s) - tp->o.y,
           p0z = LOAD4(tp->z + s) - tp->o.z;
    float4 p1x = LOAD4(tp->x + vs + s) - tp->o.x, p1y = LOAD4(tp->y + vs + s) - tp->o.y,
           p1z = LOAD4(tp->z + vs + s) - tp->o.z;
    float4 p2x = LOAD4(tp->x + 2 * vs + s) - tp->o.x, p2y = LOAD4(tp->y + 2 * vs + s) - tp->o.y,
           p2z = LOAD4(tp->z + 2 * vs + s) - tp->o.z;
    WATERTIGHT(float4, int4, diff_of_products4, r->ds.x, r->ds.y, r->ds.z, *tmax)
    ok &= (int4)(0, 1, 2, 3) < count;
    if (any)
        return (ok.x | ok.y | ok.z | ok.w) ? 0 : -1;
    float4 tv = ok ? t : INFINITY;
    float best = mn(mn(tv.x, tv.y), mn(tv.z, tv.w));
    bool none = best == INFINITY;
    /* the lowest lane at the minimum as a one-lane mask; its barycentrics are the OR of the
     * masked bits (the other lanes give 0) */
    int4 eq = tv == best;
    int4 first = eq & ~(int4)(0, eq.x, eq.x | eq.y, eq.x | eq.y | eq.z);
    int lane = (first.y & 1) | (first.z & 2) | (first.w & 3);
    int4 i1 = as_int4(e1 * inv) & first, i2 = as_int4(e2 * inv) & first;
    float2 b = as_float2((int2)(i1.x | i1.y | i1.z | i1.w, i2.x | i2.y | i2.z | i2.w));
    *tmax = none ? *tmax : best;
    *bary = (int2)(-none) ? *bary : b;
    return none ? -1 : lane;
}

/* Eight rays in float8 lanes, for packet traversal (traverse.h): rays that share their
 * dominant axis kz, so the watertight test's permutation is the packet's and each triangle
 * is loaded once for all eight (its coordinates broadcast to the lanes). Per lane the
 * arithmetic is make_ray's and WATERTIGHT's, so a ray's hit has the same t either way. */
typedef struct {
    float8 ox, oy, oz, ix, iy, iz; /* origins, inverse directions (make_ray's clamp) */
    float8 px, py, pz;             /* origins permuted by kz */
    float8 sx, sy, sz;             /* shear coefficients (Ray.ds) */
    float8 t, b1, b2;              /* nearest hit so far (tmax on entry), its barycentrics */
    int8 slot;                     /* -1: none */
} RayPacket;

#define LANES8(r, f) (float8)((r)[0].f, (r)[1].f, (r)[2].f, (r)[3].f, (r)[4].f, (r)[5].f, \
                              (r)[6].f, (r)[7].f)

/* Rays further apart than ~18 degrees from a packet's first are not traced as one: a guard
 * for callers of trace8 whose rays are not as coherent as a camera's (8 neighbouring pixels
 * lie well inside it). */
#define PACKET_COS 0.95f

/* True if the rays r[0..7] share their dominant axis kz. */
ALWAYS_INLINE bool same_kz8(const Ray *r)
{
    bool same = true;
    for (int l = 1; l < 8; ++l)
        same &= r[l].kz == r[0].kz;
    return same;
}

/* The rays r[0..7], sharing kz, with tmax t[0..7] as a packet (no hits yet). */
ALWAYS_INLINE void packet_fill(RayPacket *P, const Ray *r, const float *t)
{
    int kz = r[0].kz;
    P->ox = LANES8(r, o.x);
    P->oy = LANES8(r, o.y);
    P->oz = LANES8(r, o.z);
    P->ix = LANES8(r, inv_d.x);
    P->iy = LANES8(r, inv_d.y);
    P->iz = LANES8(r, inv_d.z);
    P->sx = LANES8(r, ds.x);
    P->sy = LANES8(r, ds.y);
    P->sz = LANES8(r, ds.z);
    /* permute_kz's cyclic shift, on whole lanes */
    P->px = kz == 0 ? P->oy : (kz == 1 ? P->oz : P->ox);
    P->py = kz == 0 ? P->oz : (kz == 1 ? P->ox : P->oy);
    P->pz = kz == 0 ? P->ox : (kz == 1 ? P->oy : P->oz);
    P->t = (float8)(t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7]);
    P->b1 = P->b2 = (float8)(0.0f);
    P->slot = (int8)(-1);
}

/* The packet of rays r[0..7] with tmax t[0..7]; false unless they share kz and every
 * direction lies within acos(PACKET_COS) of ray 0's. */
ALWAYS_INLINE bool packet_make(RayPacket *P, const Ray *r, const float *t)
{
    if (!same_kz8(r))
        return false;
    /* directions scaled by 1 / |d_kz| (Ray.ds.z): largest component 1, no overflow */
    float8 a = fabs(LANES8(r, ds.z));
    float8 ux = LANES8(r, d.x) * a, uy = LANES8(r, d.y) * a, uz = LANES8(r, d.z) * a;
    float8 dot = ux * ux.s0 + uy * uy.s0 + uz * uz.s0;
    float8 n2 = ux * ux + uy * uy + uz * uz;
    int8 in = (dot > 0.0f) & (dot * dot >= (PACKET_COS * PACKET_COS) * n2 * n2.s0);
    int4 i4 = in.lo & in.hi;
    int2 i2 = i4.lo & i4.hi;
    if (!(i2.x & i2.y))
        return false;
    packet_fill(P, r, t);
    return true;
}

/* Watertight test of slot s against the packet's eight rays (tp: the packet's kz): lanes
 * hit in (0, t) take it as their nearest (a tie keeps the earlier slot, as in tri_hit4);
 * returns the mask of those lanes. */
ALWAYS_INLINE int8 tri_hit8(RayPacket *P, const TriPlanes *tp, int s)
{
    const int vs = tp->vstride;
    float8 p0x = tp->x[s] - P->px, p0y = tp->y[s] - P->py, p0z = tp->z[s] - P->pz;
    float8 p1x = tp->x[vs + s] - P->px, p1y = tp->y[vs + s] - P->py,
           p1z = tp->z[vs + s] - P->pz;
    float8 p2x = tp->x[2 * vs + s] - P->px, p2y = tp->y[2 * vs + s] - P->py,
           p2z = tp->z[2 * vs + s] - P->pz;
    WATERTIGHT(float8, int8, diff_of_products8, P->sx, P->sy, P->sz, P->t)
    P->t = ok ? t : P->t;
    P->slot = ok ? (int8)(s) : P->slot;
    P->b1 = ok ? e1 * inv : P->b1;
    P->b2 = ok ? e2 * inv : P->b2;
    return ok;
}

/* Eight rays of any directions in float8 lanes, each permuted by its own dominant axis, for
 * small scenes traced without the BVH (BVH_FLAT, traverse.h): k0, k1 mark the lanes whose kz
 * is 0, 1. Per lane the arithmetic is make_ray's and WATERTIGHT's, so a ray's hit t is the
 * one tri_hit4 gives. */
typedef struct {
    float8 px, py, pz; /* origins permuted by each lane's kz */
    float8 sx, sy, sz; /* shear coefficients (Ray.ds) */
    float8 t, b1, b2;  /* nearest hit so far (tmax on entry), its barycentrics */
    int8 slot;         /* -1: none */
    int8 k0, k1;
} RayLanes;

/* v = (x, y, z) with each lane's kz last, cyclically (permute_kz per lane). */
#define PERMUTE_LANES(L, x, y, z, px, py, pz)                                             \
    float8 px = (L)->k0 ? (y) : ((L)->k1 ? (z) : (x));                                     \
    float8 py = (L)->k0 ? (z) : ((L)->k1 ? (x) : (y));                                     \
    float8 pz = (L)->k0 ? (x) : ((L)->k1 ? (y) : (z));

ALWAYS_INLINE void lanes_make(RayLanes *L, const Ray *r, const float *t)
{
    int8 kz = (int8)(r[0].kz, r[1].kz, r[2].kz, r[3].kz, r[4].kz, r[5].kz, r[6].kz, r[7].kz);
    L->k0 = kz == 0;
    L->k1 = kz == 1;
    PERMUTE_LANES(L, LANES8(r, o.x), LANES8(r, o.y), LANES8(r, o.z), px, py, pz)
    L->px = px;
    L->py = py;
    L->pz = pz;
    L->sx = LANES8(r, ds.x);
    L->sy = LANES8(r, ds.y);
    L->sz = LANES8(r, ds.z);
    L->t = (float8)(t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7]);
    L->b1 = L->b2 = (float8)(0.0f);
    L->slot = (int8)(-1);
}

/* Watertight test of slot s (planes from base, np floats apart) against the eight lanes:
 * lanes hit in (0, t) take it as their nearest (a tie keeps the earlier slot, as in
 * tri_hit4). */
ALWAYS_INLINE void lanes_hit(RayLanes *L, __global const float *base, int np, int s)
{
    __global const float *v = base + s;
    PERMUTE_LANES(L, (float8)(v[0]), (float8)(v[np]), (float8)(v[2 * np]), p0x, p0y, p0z)
    PERMUTE_LANES(L, (float8)(v[3 * np]), (float8)(v[4 * np]), (float8)(v[5 * np]), p1x, p1y,
                  p1z)
    PERMUTE_LANES(L, (float8)(v[6 * np]), (float8)(v[7 * np]), (float8)(v[8 * np]), p2x, p2y,
                  p2z)
    p0x -= L->px; p0y -= L->py; p0z -= L->pz;
    p1x -= L->px; p1y -= L->py; p1z -= L->pz;
    p2x -= L->px; p2y -= L->py; p2z -= L->pz;
    WATERTIGHT(float8, int8, diff_of_products8, L->sx, L->sy, L->sz, L->t)
    L->t = ok ? t : L->t;
    L->slot = ok ? (int8)(s) : L->slot;
    L->b1 = ok ? e1 * inv : L->b1;
    L->b2 = ok ? e2 * inv : L->b2;
}

/* Origin for a ray leaving point p on the side of unit normal n (n already faces the new
 * direction). scene_eps is the absolute offset used near the origin (a fraction of the
 * scene size, set by the host). All three axes in one float4 pass with vector selects:
 * cheaper than per-axis scalar code, for the same bits (docs/PERF.md: Render). */
ALWAYS_INLINE float3 offset_ray_origin(float3 p, float3 n, float scene_eps)
{
    float4 p4 = (float4)(p, 0.0f), n4 = (float4)(n, 0.0f);
    float4 q = p4 + scene_eps * n4; /* near the origin: an absolute offset */
    int4 o = convert_int4(256.0f * n4); /* elsewhere: 256 n ulps of p's own magnitude */
    float4 u = as_float4(as_int4(p4) + (p4 < 0.0f ? -o : o));
    float4 a = as_float4(as_int4(p4) & 0x7fffffff);
    return (a < scene_eps * 2048.0f ? q : u).xyz;
}

#endif

/* traverse.h - BVH traversal: closest hit and any hit, two rays at a time, one visit step;
 * and closest hits of coherent rays as packets of eight (trace8, at the end).
 *
 * Layout (clcache/accel/bvh8.py collapses clcache/accel/bvh.py's binary BVH;
 * clcache/accel/accel.py uploads it and launches accel.cl; the renderer and the photon pass
 * include this file):
 *   nodes: 8 float8 per 8-wide node: rows 0-2 the children's box minima x, y, z, rows 3-5
 *          the maxima, row 6 child references, row 7 counts (int bits): count >= 0 is a
 *          leaf of that many slots from ref, count -1 an interior node ref; unused lanes
 *          have empty boxes.
 *   tris:  triangle planes in BVH leaf order (TriPlanes in geometry.h).
 * Closest hit: a stack entry is a node's lane (node * 8 + lane) and its entry distance; the
 * lane's reference and count are read back from the node when it is popped (the lanes come
 * out of the sort in any order). Any hit: the child's reference and count themselves, in
 * lane order, and no distance: every entered child starts before tmax, which does not change
 * until the ray is done, so a pop needs no node read and no distance test (docs/PERF.md:
 * Traversal). Every visited node pushes at most seven children, so the stack holds at most
 * 7 * levels + 1 entries; a closest-hit push writes eight from the top at once, so BVH_STACK
 * (a -D option, clcache/accel/accel.py stack_size) is set at least seven entries above that
 * (a packet's stack is the closest hit's). Kernels give each work-item two rays (ray_pair,
 * trace_pair below), or eight coherent ones (trace8). Small meshes (BVH_FLAT) take closest
 * hits eight rays at a time against every triangle instead (flat_closest8). */
#ifndef CLCACHE_TRAVERSE_H
#define CLCACHE_TRAVERSE_H
#include "accel/geometry.h"

#ifndef BVH_STACK
#define BVH_STACK 64
#endif

/* Kernels of a small mesh (BVH_FLAT) sort their rays in local memory (kz_sort), sized
 * by the work-group (WG_SIZE, clcache/core/device.py). */
#if BVH_FLAT
#define FLAT_WG __attribute__((reqd_work_group_size(WG_SIZE, 1, 1)))
#else
#define FLAT_WG
#endif

/* Counting hooks: empty here; scripts/bench_kernels.py defines COUNT_TESTS to count node
 * tests and triangle lanes per ray in Trav.count with this same code. */
#ifdef COUNT_TESTS
#define COUNT(st, k, v) ((st)->count[k] += (v))
#else
#define COUNT(st, k, v)
#endif

typedef struct {
    float t;
    float2 bary;
    int slot; /* -1 on a miss */
} Hit;

/* One ray's traversal, advanced one visit at a time so that two rays can interleave. */
typedef struct {
    int lstack[BVH_STACK];   /* closest hit: node * 8 + lane; any hit: the child's ref */
    int cstack[BVH_STACK];   /* any hit: the child's count */
    float dstack[BVH_STACK]; /* closest hit: the lane's entry distance (a lower bound) */
    TriPlanes tp;
    int nx, ny, nz; /* near-plane rows of the node layout, by the direction's signs */
    int sp, ref, cnt;
    bool found;
#ifdef COUNT_TESTS
    int count[2];
#endif
} Trav;

ALWAYS_INLINE void trav_begin(Trav *st, __global const float *tris, const Ray *r)
{
    st->tp = tri_planes(tris, r);
    st->nx = r->inv_d.x >= 0.0f ? 0 : 3;
    st->ny = r->inv_d.y >= 0.0f ? 1 : 4;
    st->nz = r->inv_d.z >= 0.0f ? 2 : 5;
    st->sp = 0;
    st->ref = 0; /* the root */
    st->cnt = -1;
    st->found = false;
#ifdef COUNT_TESTS
    st->count[0] = st->count[1] = 0;
#endif
}

/* A child's sort key puts entered children far to near, then missed ones: minus its entry
 * distance's bits (>= 0, so they order as the floats do) with 7 - lane in the three low
 * mantissa bits, cleared first; a miss is INT_MAX. Clearing the bits lowers the distance,
 * so a culling test on it stays conservative; on equal distances the lower lane is nearer
 * (as a loop over the lanes would take them). */
#define KEY_MISS 0x7FFFFFFF
#define KEY_LANE(k) (7 - ((k) & 7))
#define KEY_DIST8(k) as_float8(-((k) & ~7))

#ifdef __clang__
#define SHUFFLE8(v, a, b, c, d, e, f, g, h) __builtin_shufflevector(v, v, a, b, c, d, e, f, g, h)
#else
#define SHUFFLE8(v, a, b, c, d, e, f, g, h) shuffle(v, (uint8)(a, b, c, d, e, f, g, h))
#endif

/* One stage of a bitonic network over eight lanes: each lane meets the partner named by
 * the shuffle; lanes marked -1 keep the larger key. Vector ternaries, not OpenCL's
 * shuffle()/select() builtins, which PoCL does not lower to single instructions
 * (docs/PERF.md: Traversal). */
#define BITONIC(k, a, b, c, d, e, f, g, h, m0, m1, m2, m3, m4, m5, m6, m7)                 \
    {                                                                                  \
        int8 o = SHUFFLE8(k, a, b, c, d, e, f, g, h);                                  \
        int8 lo = o < k ? o : k, hi = o < k ? k : o;                                   \
        k = (int8)(m0, m1, m2, m3, m4, m5, m6, m7) ? hi : lo;                          \
    }

/* Eight keys in ascending order (six stages, 24 vector operations). */
ALWAYS_INLINE int8 sort8(int8 k)
{
    BITONIC(k, 1, 0, 3, 2, 5, 4, 7, 6, 0, -1, -1, 0, 0, -1, -1, 0)
    BITONIC(k, 2, 3, 0, 1, 6, 7, 4, 5, 0, 0, -1, -1, -1, -1, 0, 0)
    BITONIC(k, 1, 0, 3, 2, 5, 4, 7, 6, 0, -1, 0, -1, -1, 0, -1, 0)
    BITONIC(k, 4, 5, 6, 7, 0, 1, 2, 3, 0, 0, 0, 0, -1, -1, -1, -1)
    BITONIC(k, 2, 3, 0, 1, 6, 7, 4, 5, 0, 0, -1, -1, 0, 0, -1, -1)
    BITONIC(k, 1, 0, 3, 2, 5, 4, 7, 6, 0, -1, 0, -1, 0, -1, 0, -1)
    return k;
}

ALWAYS_INLINE float8 mn8(float8 a, float8 b) { return a < b ? a : b; }
ALWAYS_INLINE float8 mx8(float8 a, float8 b) { return a > b ? a : b; }

/* Push lane l's child (refs, cnts: the node's rows 6 and 7) onto an any-hit stack if `in`
 * marks it entered (branch-free: the slot is always written). */
#define PUSH_ANY(rs, cs, l)                                                            \
    {                                                                                  \
        (rs)[sp] = refs.s##l;                                                          \
        (cs)[sp] = cnts.s##l;                                                          \
        sp += in.s##l & 1;                                                             \
    }
#define PUSH_ANY7(rs, cs)                                                              \
    PUSH_ANY(rs, cs, 7) PUSH_ANY(rs, cs, 6) PUSH_ANY(rs, cs, 5) PUSH_ANY(rs, cs, 4)    \
    PUSH_ANY(rs, cs, 3) PUSH_ANY(rs, cs, 2) PUSH_ANY(rs, cs, 1)

/* The child in lane e & 7 of node e / 8 (a closest-hit stack entry): its reference and
 * count, from the node's rows 6 and 7. */
ALWAYS_INLINE void lane_child(__global const float8 *nodes, int e, int *ref, int *cnt)
{
    __global const int *lane = (__global const int *)(nodes + (e & ~7) + 6) + (e & 7);
    *ref = lane[0];
    *cnt = lane[8];
}

/* Closest hit: the children of node ref that were entered (lanes `in`, entry distances tn)
 * onto the stack at sp, far to near: all eight sorted keys go as two vector stores (lanes,
 * distances), missed ones last. Returns how many were entered; the nearest is then entry
 * sp + entered - 1. */
ALWAYS_INLINE int push_entered(int *lstack, float *dstack, int sp, int ref, int8 in,
                               float8 tn)
{
    int8 key = in ? -(as_int8(tn) & ~7) | (int8)(7, 6, 5, 4, 3, 2, 1, 0) : (int8)(KEY_MISS);
    key = sort8(key);
    int8 lanes = (int8)(8 * ref) + KEY_LANE(key);
    float8 dist = KEY_DIST8(key);
    __builtin_memcpy(lstack + sp, &lanes, sizeof(lanes)); /* unaligned stores */
    __builtin_memcpy(dstack + sp, &dist, sizeof(dist));
    int8 c = in & 1;
    int4 c4 = c.lo + c.hi;
    int2 c2 = c4.lo + c4.hi;
    return c2.x + c2.y;
}

/* One visit; true when the ray is done (with ``any``: at its first hit in (0, h->t)).
 * A leaf tests its triangles; a node tests its eight boxes at once. Closest hit: the sort
 * puts the entered children far to near, all eight keys go onto the stack as two vector
 * stores (lanes, distances), the stack top moves past the entered ones but the nearest,
 * which is the next visit (rather than seven scalar pushes from a vstore8, a library call on
 * PoCL: docs/PERF.md: Traversal); a pop takes the nearest entry still closer than the
 * hit. Any hit: lane order, lane 0 next. */
ALWAYS_INLINE bool trav_step(Trav *st, __global const float8 *nodes, const Ray *r, Hit *h,
                             bool any)
{
    const float g = 1.0f + 2.0f * GAMMA3;
    int ref = st->ref, cnt = st->cnt, sp = st->sp;
    if (cnt >= 0) {
        COUNT(st, 1, cnt);
        for (int s = ref; s < ref + cnt; s += 4) { /* one pass unless leaves exceed 4 */
            int lane = tri_hit4(r, &st->tp, s, ref + cnt - s, &h->t, &h->bary, any);
            if (any) {
                if (lane >= 0) {
                    st->found = true;
                    return true;
                }
            } else {
                h->slot = lane >= 0 ? s + lane : h->slot;
                st->found |= lane >= 0;
            }
        }
    } else {
        COUNT(st, 0, 1);
        __global const float8 *nd = nodes + NODE_ROWS * ref;
        const int nx = st->nx, ny = st->ny, nz = st->nz;
        float8 tnx = (nd[nx] - r->o.x) * r->inv_d.x, tfx = (nd[3 - nx] - r->o.x) * r->inv_d.x;
        float8 tny = (nd[ny] - r->o.y) * r->inv_d.y, tfy = (nd[5 - ny] - r->o.y) * r->inv_d.y;
        float8 tnz = (nd[nz] - r->o.z) * r->inv_d.z, tfz = (nd[7 - nz] - r->o.z) * r->inv_d.z;
        float8 tn = mx8(mx8(tnx, tny), mx8(tnz, (float8)(0.0f)));
        float8 tf = mn8(mn8(tfx, tfy), mn8(tfz, (float8)(h->t)));
        int8 in = tn <= tf * g;
        if (any) {
            int8 refs = as_int8(nd[6]), cnts = as_int8(nd[7]);
            PUSH_ANY7(st->lstack, st->cstack)
            if (in.s0) {
                st->ref = refs.s0;
                st->cnt = cnts.s0;
                st->sp = sp;
                return false;
            }
        } else {
            int entered = push_entered(st->lstack, st->dstack, sp, ref, in, tn);
            if (entered > 0) { /* the nearest is the last entered key */
                sp += entered - 1;
                lane_child(nodes, st->lstack[sp], &st->ref, &st->cnt);
                st->sp = sp;
                return false;
            }
        }
    }
    if (any) {
        if (sp == 0)
            return true;
        --sp;
        st->ref = st->lstack[sp];
        st->cnt = st->cstack[sp];
        st->sp = sp;
        return false;
    }
    for (;;) {
        if (sp == 0)
            return true;
        --sp;
        if (st->dstack[sp] <= h->t)
            break;
    }
    lane_child(nodes, st->lstack[sp], &st->ref, &st->cnt);
    st->sp = sp;
    return false;
}

/* Closest hit of one ray in (0, h->t): a photon path whose pair has ended (photons.cl). */
ALWAYS_INLINE void trace_closest(__global const float8 *nodes, __global const float *tris,
                                 const Ray *r, Hit *h)
{
    Trav st;
    trav_begin(&st, tris, r);
    while (!trav_step(&st, nodes, r, h, false))
        ;
}

/* This work-item's two rays: i and i + (n + 1) / 2 of n (kernels launch (n + 1) / 2
 * work-items: Accel.ray_pairs on the host). False past the last pair; for odd n the last
 * work-item has one ray: *j = i and *two = false. */
ALWAYS_INLINE bool ray_pair(int n, int *i, int *j, bool *two)
{
    int half_n = (n + 1) / 2;
    *i = get_global_id(0);
    *two = *i + half_n < n;
    *j = *two ? *i + half_n : *i;
    return *i < half_n;
}

/* Two rays traced together, visit by visit: one ray's visit is a chain of dependent loads
 * and compares, so the core overlaps it with the other's (docs/PERF.md: Traversal). h->t
 * holds each ray's tmax on entry; the second ray is skipped
 * unless ``two``. Closest hit (any = false) leaves each hit in h->slot (-1: none). Returns
 * bit 0 if the first ray hit something (any: is occluded), bit 1 for the second. */
ALWAYS_INLINE int trace_pair(__global const float8 *nodes, __global const float *tris,
                             const Ray *r0, Hit *h0, const Ray *r1, Hit *h1, bool two,
                             bool any)
{
    Trav s0, s1;
    trav_begin(&s0, tris, r0);
    if (two)
        trav_begin(&s1, tris, r1);
    bool d0 = false, d1 = !two;
    while (!(d0 & d1)) {
        if (!d0)
            d0 = trav_step(&s0, nodes, r0, h0, any);
        if (!d1)
            d1 = trav_step(&s1, nodes, r1, h1, any);
    }
    return (s0.found ? 1 : 0) | (two && s1.found ? 2 : 0);
}

/* Packets: eight coherent rays (a camera's, through neighbouring pixels) visit nearly the same
 * nodes, so one closest-hit traversal serves all eight, one ray per float8 lane (RayPacket,
 * geometry.h): a node tests each child's box against the eight lanes and the packet enters
 * the children any lane enters, nearest first by the lanes' smallest entry distance; a leaf
 * tests each triangle against the eight (tri_hit8). Camera rays gain over trace_pair;
 * incoherent rays, even sharing kz, and shadow rays in a large scene lose (each lane pays for
 * the union of the nodes), so only the camera's rays take them (extend_coherent,
 * Accel.intersect(coherent=True); docs/PERF.md: Traversal). The per-lane box and
 * triangle arithmetic is trav_step's, so a ray's entered boxes and hit t are the same either
 * way (on an exact tie of two triangles in different leaves the packet may keep the other). */

ALWAYS_INLINE float hmin8(float8 v)
{
    float4 a = mn4(v.lo, v.hi);
    return mn(mn(a.x, a.y), mn(a.z, a.w));
}

ALWAYS_INLINE float hmax8(float8 v)
{
    float4 a = mx4(v.lo, v.hi);
    return mx(mx(a.x, a.y), mx(a.z, a.w));
}

/* The smallest entry distance of the packet's lanes into child c of the node whose rows (as
 * floats) start at nd, +inf if no lane enters. Each lane's near planes follow its
 * direction's signs, as in trav_step. */
ALWAYS_INLINE float packet_enter(const RayPacket *P, __global const float *nd, int c,
                                 int8 negx, int8 negy, int8 negz)
{
    const float g = 1.0f + 2.0f * GAMMA3;
    float8 lx = nd[c], ly = nd[8 + c], lz = nd[16 + c];
    float8 hx = nd[24 + c], hy = nd[32 + c], hz = nd[40 + c];
    float8 tnx = ((negx ? hx : lx) - P->ox) * P->ix, tfx = ((negx ? lx : hx) - P->ox) * P->ix;
    float8 tny = ((negy ? hy : ly) - P->oy) * P->iy, tfy = ((negy ? ly : hy) - P->oy) * P->iy;
    float8 tnz = ((negz ? hz : lz) - P->oz) * P->iz, tfz = ((negz ? lz : hz) - P->oz) * P->iz;
    float8 tn = mx8(mx8(tnx, tny), mx8(tnz, (float8)(0.0f)));
    float8 tf = mn8(mn8(tfx, tfy), mn8(tfz, P->t));
    return hmin8(tn <= tf * g ? tn : (float8)(INFINITY));
}

/* Closest hits of a packet (P->t: each lane's tmax on entry; the hits left in P). The stack
 * holds node lanes and the packet's entry distances, sorted as trav_step's closest hit
 * does; a pop skips entries beyond every lane's nearest hit. */
ALWAYS_INLINE void trace_packet(__global const float8 *nodes, const TriPlanes *tp,
                                RayPacket *P)
{
    int lstack[BVH_STACK];
    float dstack[BVH_STACK];
    int sp = 0, ref = 0, cnt = -1;
    int8 negx = P->ix < 0.0f, negy = P->iy < 0.0f, negz = P->iz < 0.0f;
    for (;;) {
        bool descend = false;
        if (cnt >= 0) {
            for (int s = ref; s < ref + cnt; ++s)
                tri_hit8(P, tp, s);
        } else {
            __global const float *nd = (__global const float *)(nodes + NODE_ROWS * ref);
            float d[8];
            for (int c = 0; c < 8; ++c)
                d[c] = packet_enter(P, nd, c, negx, negy, negz);
            float8 dist = (float8)(d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]);
            int entered = push_entered(lstack, dstack, sp, ref, dist < INFINITY, dist);
            if (entered > 0) { /* the nearest is the last entered key */
                sp += entered - 1;
                descend = true;
            }
        }
        if (!descend) {
            float tmax = hmax8(P->t);
            for (;;) {
                if (sp == 0)
                    return;
                --sp;
                if (dstack[sp] <= tmax)
                    break;
            }
        }
        lane_child(nodes, lstack[sp], &ref, &cnt);
    }
}

/* Any hits of a packet (P->t: each lane's tmax): the mask of lanes occluded in (0, tmax).
 * An occluded lane leaves the packet (its t set to -1, which no box or triangle test then
 * passes) and the traversal ends once all have; the children any lane enters are taken in
 * lane order, as trav_step's any hit takes them. Shadow rays of a small mesh take it,
 * grouped by their dominant axis (kz_sorted8), where it beats pairs (docs/PERF.md:
 * Traversal). */
ALWAYS_INLINE int8 trace_packet_any(__global const float8 *nodes, const TriPlanes *tp,
                                    RayPacket *P)
{
    int rstack[BVH_STACK], cstack[BVH_STACK];
    int sp = 0, ref = 0, cnt = -1;
    int8 occ = (int8)(0);
    int8 negx = P->ix < 0.0f, negy = P->iy < 0.0f, negz = P->iz < 0.0f;
    for (;;) {
        if (cnt >= 0) {
            for (int s = ref; s < ref + cnt; ++s) {
                int8 ok = tri_hit8(P, tp, s);
                occ |= ok;
                P->t = ok ? (float8)(-1.0f) : P->t;
            }
            int4 a = occ.lo & occ.hi;
            int2 b = a.lo & a.hi;
            if (b.x & b.y)
                return occ;
        } else {
            __global const float8 *node = nodes + NODE_ROWS * ref;
            __global const float *nd = (__global const float *)node;
            int8 refs = as_int8(node[6]), cnts = as_int8(node[7]);
            float d[8];
            for (int c = 0; c < 8; ++c)
                d[c] = packet_enter(P, nd, c, negx, negy, negz);
            int8 in = (float8)(d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]) < INFINITY;
            PUSH_ANY7(rstack, cstack)
            if (in.s0) {
                ref = refs.s0;
                cnt = cnts.s0;
                continue;
            }
        }
        if (sp == 0)
            return occ;
        --sp;
        ref = rstack[sp];
        cnt = cstack[sp];
    }
}

/* Hits left in lanes (t, barycentrics b1, b2, slot) copied out to h[0..7]. */
ALWAYS_INLINE void lanes_out(float8 tv, float8 b1v, float8 b2v, int8 slotv, Hit *h)
{
    float t[8], b1[8], b2[8];
    int slot[8];
    __builtin_memcpy(t, &tv, sizeof(t));
    __builtin_memcpy(b1, &b1v, sizeof(b1));
    __builtin_memcpy(b2, &b2v, sizeof(b2));
    __builtin_memcpy(slot, &slotv, sizeof(slot));
    for (int l = 0; l < 8; ++l) {
        h[l].t = t[l];
        h[l].bary = (float2)(b1[l], b2[l]);
        h[l].slot = slot[l];
    }
}

#if BVH_FLAT
/* Small meshes (BVH_FLAT: clcache/accel/accel.py sets it up to FLAT_MAX triangles): eight
 * rays of any directions, one a float8 lane, test every triangle, and no BVH. There the
 * traversal's cost is the latency of its dependent steps, not its tests, so testing them all
 * is cheaper (scripts/bench_flat.py; docs/PERF.md: Traversal). Eight rays that share their
 * dominant axis take the packets' triangle test (tri_hit8: one permutation, broadcast
 * loads); others permute each lane (lanes_hit, dearer; kz_sorted8 below makes most
 * groups share it). Closest hits of r[0..7] with tmax h[l].t, left in h as trace_pair leaves
 * them; tris[1] holds the triangle count. */
ALWAYS_INLINE void flat_closest8(__global const float *tris, const Ray *r, Hit *h)
{
    float tmax[8];
    for (int l = 0; l < 8; ++l)
        tmax[l] = h[l].t;
    int np = as_int(tris[0]), n = as_int(tris[1]);
    if (same_kz8(r)) {
        RayPacket P;
        packet_fill(&P, r, tmax);
        TriPlanes tp = tri_planes(tris, r);
        for (int s = 0; s < n; ++s)
            tri_hit8(&P, &tp, s);
        lanes_out(P.t, P.b1, P.b2, P.slot, h);
    } else {
        RayLanes L;
        lanes_make(&L, r, tmax);
        for (int s = 0; s < n; ++s)
            lanes_hit(&L, tris + TRI_HEADER, np, s);
        lanes_out(L.t, L.b1, L.b2, L.slot, h);
    }
}

/* Any hits of r[0..7] in (0, h[l].t), of which the first `count` are real: bit l set where
 * ray l is occluded. Eight that share kz go as one packet (trace_packet_any), others in
 * pairs. Testing every triangle instead gained nothing: most shadow rays are unoccluded and
 * would test all (docs/PERF.md: Traversal). */
ALWAYS_INLINE int occluded8(__global const float8 *nodes, __global const float *tris,
                            const Ray *r, const Hit *h, int count)
{
    int occ = 0;
    if (same_kz8(r)) {
        RayPacket P;
        float tmax[8];
        for (int l = 0; l < 8; ++l)
            tmax[l] = h[l].t;
        packet_fill(&P, r, tmax);
        TriPlanes tp = tri_planes(tris, r);
        int8 bit = trace_packet_any(nodes, &tp, &P) & (int8)(1, 2, 4, 8, 16, 32, 64, 128);
        int4 a = bit.lo | bit.hi;
        int2 b = a.lo | a.hi;
        return b.x | b.y;
    }
    for (int l = 0; l < count; l += 2) {
        Hit h0 = h[l], h1 = h[l + 1];
        occ |= trace_pair(nodes, tris, r + l, &h0, r + l + 1, &h1, l + 1 < count, true) << l;
    }
    return occ;
}

/* Entries 0 .. m-1 of a work-group's rays, ids[e] (ids 0: e itself) with dominant axis
 * kzs[e] (3: left out), ordered by axis into sorted[] (a counting sort by work-item 0; the
 * rest of the order kept), so that all but at most two of its work-items' eight-ray groups
 * share kz; how many were kept goes to *kept (unless it is 0). Every work-item of the group
 * must call it (barriers). */
ALWAYS_INLINE void kz_sort(int m, __local const int *ids, __local const uchar *kzs,
                           __local int *sorted, __local int *kept)
{
    barrier(CLK_LOCAL_MEM_FENCE);
    if (get_local_id(0) == 0) {
        int c[4] = {0, 0, 0, 0};
        for (int e = 0; e < m; ++e)
            ++c[kzs[e]];
        int o[4] = {0, c[0], c[0] + c[1], c[0] + c[1] + c[2]};
        for (int e = 0; e < m; ++e)
            sorted[o[kzs[e]]++] = ids ? ids[e] : e;
        if (kept)
            *kept = o[2];
    }
    barrier(CLK_LOCAL_MEM_FENCE);
}

/* This work-item's eight of the first `kept` sorted entries in ray[] (a short last group
 * repeats its last); returns how many are real (0: none). */
ALWAYS_INLINE int sorted_group8(int kept, __local const int *sorted, int *ray)
{
    int lid = get_local_id(0);
    int count = mxi(0, mni(kept - 8 * lid, 8));
    for (int l = 0; l < 8; ++l)
        ray[l] = count > 0 ? sorted[8 * lid + mni(l, count - 1)] : 0;
    return count;
}

/* Entries 8 WG_SIZE g .. of a work-group g's eight-ray groups in kz_sort's order: entry e
 * is ray queue[e] (queue 0: ray e), directions in dirs. Leaves this work-item's eight in
 * ray[] and returns how many are real, as sorted_group8. Every work-item of the group must
 * call it (barriers). */
ALWAYS_INLINE int kz_sorted8(__global const int *queue, int n, __global const float4 *dirs,
                             __local int *ids, __local uchar *kzs, __local int *sorted,
                             int *ray)
{
    const int per = 8 * WG_SIZE;
    int lid = get_local_id(0), base = per * get_group_id(0);
    int m = mxi(0, mni(n - base, per));
    for (int l = 0; l < 8; ++l) {
        int e = 8 * lid + l;
        if (e < m) {
            int id = queue ? queue[base + e] : base + e;
            ids[e] = id;
            kzs[e] = dominant_axis(abs3(dirs[id].xyz)); /* make_ray's */
        }
    }
    kz_sort(m, ids, kzs, sorted, 0);
    return sorted_group8(m, sorted, ray);
}

/* The local arrays of kz_sorted8, declared at a kernel's scope (OpenCL allows no other). */
#define KZ_SORT_LOCALS                                                                    \
    __local int ids[8 * WG_SIZE], sorted[8 * WG_SIZE];                                    \
    __local uchar kzs[8 * WG_SIZE];

/* kz_sorted8's eight rays (in ray[]) as r[0..7], tmax from their origins' w, no hit yet;
 * returns how many are real. Every work-item of the group must call it (barriers). */
ALWAYS_INLINE int sorted_rays8(__global const int *queue, int n, __global const float4 *orig,
                               __global const float4 *dirs, __local int *ids,
                               __local uchar *kzs, __local int *sorted, int *ray, Ray *r,
                               Hit *h)
{
    int count = kz_sorted8(queue, n, dirs, ids, kzs, sorted, ray);
    for (int l = 0; count > 0 && l < 8; ++l) {
        float4 o = orig[ray[l]];
        r[l] = make_ray(o.xyz, dirs[ray[l]].xyz);
        h[l].t = o.w;
        h[l].slot = -1;
    }
    return count;
}
#endif

/* Closest hits of eight rays r[0..7] (h[l].t: tmax in; the hit out, as trace_pair leaves
 * it), of which the first `count` are real: one packet where packet_make accepts them
 * (coherent rays), else all eight against every triangle in a small scene (BVH_FLAT) or
 * trace_pair on lanes (0, 1), (2, 3), ... */
ALWAYS_INLINE void trace8(__global const float8 *nodes, __global const float *tris,
                          const Ray *r, Hit *h, int count)
{
    RayPacket P;
    float tmax[8];
    for (int l = 0; l < 8; ++l)
        tmax[l] = h[l].t;
    if (packet_make(&P, r, tmax)) {
        TriPlanes tp = tri_planes(tris, r);
        trace_packet(nodes, &tp, &P);
        lanes_out(P.t, P.b1, P.b2, P.slot, h);
    } else {
#if BVH_FLAT
        flat_closest8(tris, r, h);
#else
        for (int l = 0; l < count; l += 2)
            trace_pair(nodes, tris, r + l, h + l, r + l + 1, h + l + 1, l + 1 < count, false);
#endif
    }
}

#endif

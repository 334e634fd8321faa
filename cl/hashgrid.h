/* hashgrid.h - the spatial hash grid of the ambient light cache (host: clcache/cache.py).
 *
 * A point p lies in cell floor(p / w) (64-bit, saturating, so no voxel width or coordinate can
 * overflow it); the cell's bucket is hash3(cell) mod T with the project's one hash function.
 * Buckets are shared by colliding cells, so a lookup keeps only photons whose own cell equals
 * the query's (recomputed from the stored position: exact, no key stored).
 *
 * Photon record (32 bytes): pos = (xyz, as_float(oct-encoded normal)), flux = (rgb, 0).
 * The normal is the surface's geometric normal turned to the side the photon arrived from. */
#ifndef CLCACHE_HASHGRID_H
#define CLCACHE_HASHGRID_H
#include "hash.h"

#define GRID_EMPTY 0xFFFFFFFFu /* key of an unused photon slot */

inline long3 grid_cell(float3 p, float inv_w)
{
    return convert_long3_sat_rtn(p * inv_w);
}

inline uint grid_bucket(long3 c, uint num_buckets)
{
    return (uint)(hash3((ulong)c.x, (ulong)c.y, (ulong)c.z) % (ulong)num_buckets);
}

/* Octahedral unit-vector encoding, 16 bits per coordinate (error < 1e-4 rad). */
inline uint oct_encode(float3 n)
{
    float s = fabs(n.x) + fabs(n.y) + fabs(n.z);
    float2 e = n.xy / (s > 0.0f ? s : 1.0f);
    if (n.z < 0.0f)
        e = (1.0f - fabs(e.yx)) * copysign((float2)(1.0f), e);
    uint2 q = convert_uint2_sat_rte((e * 0.5f + 0.5f) * 65535.0f);
    return q.x | (q.y << 16);
}

inline float3 oct_decode(uint v)
{
    float2 e = (float2)((float)(v & 0xFFFFu), (float)(v >> 16)) * (2.0f / 65535.0f) - 1.0f;
    float3 n = (float3)(e, 1.0f - fabs(e.x) - fabs(e.y));
    float t = fmax(-n.z, 0.0f);
    n.xy += select((float2)(t), (float2)(-t), isgreaterequal(n.xy, (float2)(0.0f)));
    return normalize(n);
}

#endif

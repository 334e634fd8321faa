/* rng.h - the one random number generator of clcache: PCG32 (O'Neill 2014, XSH-RR output).
 * Device-only: the seeds come from the host launches in clcache/render/integrator.py and
 * clcache/cache/photon_cache.py.
 *
 * Each sample owns a stream whose 64-bit state is seeded by hash3(seed, a, b) (e.g. pixel and
 * sample index, or photon index), so results do not depend on how work is split into launches
 * or on the order in which queued paths are processed: same seed, same image. */
#ifndef CLCACHE_RNG_H
#define CLCACHE_RNG_H
#include "core/hash.h"

#define PCG_MULT 6364136223846793005UL
#define PCG_INC 1442695040888963407UL

ALWAYS_INLINE ulong rng_seed(ulong seed, ulong a, ulong b)
{
    return hash3(seed, a, b);
}

ALWAYS_INLINE uint rng_next(ulong *state)
{
    ulong old = *state;
    *state = old * PCG_MULT + PCG_INC;
    uint xorshifted = (uint)(((old >> 18) ^ old) >> 27);
    uint rot = (uint)(old >> 59);
    return (xorshifted >> rot) | (xorshifted << ((-rot) & 31u));
}

/* Uniform float in [0, 1): the top 24 bits, so 1.0f is never returned. */
ALWAYS_INLINE float rng_float(ulong *state)
{
    return (float)(rng_next(state) >> 8) * 0x1p-24f;
}

ALWAYS_INLINE float2 rng_float2(ulong *state)
{
    float a = rng_float(state);
    return (float2)(a, rng_float(state));
}

#endif

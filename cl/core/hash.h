/* hash.h - the one hash function of clcache (device-only: clcache/core/device.py assembles it
 * into the programs that include it).
 *
 * hash64 is the splitmix64 finaliser (Steele, Lea & Flood 2014): a bijection on 64-bit words
 * whose every output bit depends on every input bit. It seeds the RNG streams of every kernel
 * (camera paths, photons) and maps voxel cells to hash-grid buckets, so all randomness and all
 * spatial hashing in the project trace back to this one function. */
#ifndef CLCACHE_HASH_H
#define CLCACHE_HASH_H
#include "core/math.h"

ALWAYS_INLINE ulong hash64(ulong x)
{
    x += 0x9E3779B97F4A7C15UL;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9UL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBUL;
    return x ^ (x >> 31);
}

/* Hash of three 64-bit words, order-sensitive. */
ALWAYS_INLINE ulong hash3(ulong a, ulong b, ulong c)
{
    return hash64(a ^ hash64(b ^ hash64(c)));
}

#endif

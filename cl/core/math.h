/* math.h - inline arithmetic for hot paths, included by every kernel (clcache/core/device.py
 * assembles it into each program; no host module reads it otherwise).
 *
 * Why: PoCL (3.0, as shipped in pocl-binary-distribution) compiles OpenCL builtins such as
 * fmin, fmax, fma, fabs, select, dot, cross and normalize as out-of-line calls that LLVM
 * refuses to inline, which turned every ray-box test into a chain of calls. These helpers
 * are plain expressions (or clang builtins that lower to single instructions) forced inline;
 * on a non-clang OpenCL compiler they fall back to the standard builtins.
 * Semantics: mn/mx are plain comparisons (the first operand wins on NaN); callers never feed
 * them NaN (see the precision policy in geometry.h).
 *
 * Division and sqrt policy (the one place it is written down): every division in cl/ has a
 * denominator that a preceding test or the construction proves non-zero and finite, and
 * every sqrt a non-negative argument; where neither can be proven the code tests first.
 *   geometry.h  1/d: zero components clamped to +-1e-30; shear 1/dp.z: |dp.z| is the
 *               largest component (a zero direction yields NaN, which every comparison in
 *               tri_hit4 rejects: no hit, no hang); 1/det with zero lanes replaced by 1
 *               (those lanes are rejected).
 *   sampling.h  onb: |sign + n.z| >= 1; disk: divides by the larger of |o.x|, |o.y|, after
 *               the (0,0) test; sqrt(max(0, .)); power heuristic: a > 0 tested, b/a may be
 *               +inf and then gives weight 0.
 *   lights.h, wavefront.cl, photons.cl: triangle normals divide by a length tested > 0;
 *               light pdfs divide by cos tested > 0 and are themselves tested > 0 before
 *               use; Russian roulette divides by a survival probability > 0 by the test
 *               that let the path survive; hashgrid.h: oct encoding divides by s > 0.
 *   cache.h     multiplications only (1/h^2 and 1/N folded on the host).
 * Debug builds (-DDEBUG_NAN=1) verify this at run time: see wavefront.cl. */
#ifndef CLCACHE_MATH_H
#define CLCACHE_MATH_H

#ifdef __clang__
#define ALWAYS_INLINE inline __attribute__((always_inline))
#define FMA(a, b, c) __builtin_fmaf((a), (b), (c))
#define SQRT(x) __builtin_sqrtf(x)
#define FLOOR(x) __builtin_floorf(x)
/* clang 14 (PoCL 3.0) has no element-wise vector fma builtin: name LLVM's intrinsic. */
float4 FMA4(float4, float4, float4) __asm("llvm.fma.v4f32");
float8 FMA8(float8, float8, float8) __asm("llvm.fma.v8f32");
float4 FLOOR4(float4) __asm("llvm.floor.v4f32");
/* An unaligned float4 load: a packed struct lowers to one unaligned vector load. */
typedef struct __attribute__((packed)) { float4 v; } float4_unaligned;
#define LOAD4(p) (((__global const float4_unaligned *)(p))->v)
#else
#define ALWAYS_INLINE inline
#define FMA(a, b, c) fma((a), (b), (c))
#define SQRT(x) sqrt(x)
#define FLOOR(x) floor(x)
#define FMA4(a, b, c) fma((a), (b), (c))
#define FMA8(a, b, c) fma((a), (b), (c))
#define FLOOR4(x) floor(x)
#define LOAD4(p) vload4(0, (p))
#endif

/* A read hint for the wavefront kernels, which load path state by queued id: a CPU
 * work-group runs its work-items in turn, so touching the state of the entry PREFETCH_AHEAD
 * places on overlaps its memory latency with this one's work (docs/PERF.md: Render). CPU
 * targets only: elsewhere it is a no-op. */
#define PREFETCH_AHEAD 8
#if defined(__clang__) && (defined(__x86_64__) || defined(__aarch64__))
#define PREFETCH(p) __builtin_prefetch((p))
#else
#define PREFETCH(p)
#endif

ALWAYS_INLINE int mni(int a, int b) { return a < b ? a : b; } /* min() is a call on PoCL */
ALWAYS_INLINE int mxi(int a, int b) { return a > b ? a : b; }
ALWAYS_INLINE float mn(float a, float b) { return a < b ? a : b; }
ALWAYS_INLINE float mx(float a, float b) { return a > b ? a : b; }
ALWAYS_INLINE float4 mn4(float4 a, float4 b) { return a < b ? a : b; }
ALWAYS_INLINE float4 mx4(float4 a, float4 b) { return a > b ? a : b; }
ALWAYS_INLINE float absf(float a) { return a < 0.0f ? -a : a; }
ALWAYS_INLINE float3 abs3(float3 a) { return (float3)(absf(a.x), absf(a.y), absf(a.z)); }
ALWAYS_INLINE float dot3(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
ALWAYS_INLINE float3 cross3(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
ALWAYS_INLINE float length3(float3 a) { return SQRT(dot3(a, a)); }
/* Unit vector, or (0,0,0) for a zero vector: no division by zero. */
ALWAYS_INLINE float3 unit3(float3 a)
{
    float l = length3(a);
    return l > 0.0f ? a * (1.0f / l) : (float3)(0.0f);
}
ALWAYS_INLINE float max3(float3 a) { return mx(a.x, mx(a.y, a.z)); }

#endif

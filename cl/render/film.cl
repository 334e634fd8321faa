/* film.cl - a wave's samples into the film's per-pixel sums (clcache/render/film.py adds them
 * in float64), through the pixel filter as the scene applies it (cl/render/filter.h). Launched
 * by clcache/render/integrator.py after each wave; compiled with the filter's -D options alone.
 */
#include "render/filter.h"

/* Kahan-compensated addition: the correction is fed back into every addition, so it stays
 * below an ulp of the sum (kept apart, as in Neumaier's variant, it grew on long constant runs
 * and lost digits). A value that is not finite, or would take the sum past float32's range (a
 * path whose throughput grew past 1e38, emission near FLT_MAX), is refused: false, and the sum
 * is unchanged, so the image stays finite and the host reports how many were dropped. */
ALWAYS_INLINE bool kahan_add(float4 *sum, float4 *c, float4 v)
{
    float4 y = v - *c;
    float4 t = *sum + y;
    if (!(isfinite(t.x) && isfinite(t.y) && isfinite(t.z)))
        return false;
    *c = (t - *sum) - y;
    *sum = t;
    return true;
}

/* The wave's samples (pixels p0 ..+ npix, samples 0 ..+ ns of each, radiance in L) as the
 * film's sums for the pixels o0 ..+ nout: per pixel, out[3i] = (sum of weight x radiance, sum
 * of weights), out[3i + 1] = their compensations' negation, which the host adds in float64
 * (1e5 samples of one pixel in one wave sum exactly), out[3i + 2].x = the pixel's own samples
 * dropped as not finite. Splatting, a pixel sums every sample within the filter's reach
 * (o0 ..+ nout is the wave's pixels and that margin), each weighted by the filter at its
 * offset from the pixel's centre, from the position within its pixel that generate wrote to
 * jitter. Otherwise a pixel sums its own samples (o0 = p0, nout = npix), each weighted by
 * L.w, the sampled filter's weight (generate), and its weight sum is its sample count. */
__kernel void accumulate(int width, int height, int p0, int npix, int ns, int o0, int nout,
                         __global const float4 *L, __global float4 *out
#if FILTER_SPLAT
                         , __global const float2 *jitter
#endif
                         )
{
    int i = get_global_id(0);
    if (i >= nout)
        return;
    float4 sum = (float4)(0.0f), c = (float4)(0.0f);
    int dropped = 0;
#if FILTER_SPLAT
    int o = o0 + i, ox = o % width, oy = o / width;
    for (int dy = -FILTER_NY; dy <= FILTER_NY; ++dy) {
        int qy = oy + dy;
        for (int dx = -FILTER_NX; dx <= FILTER_NX; ++dx) {
            int qx = ox + dx, q = qy * width + qx;
            if (qy < 0 || qy >= height || qx < 0 || qx >= width || q < p0 || q >= p0 + npix)
                continue;
            for (int s = 0; s < ns; ++s) {
                float2 j = jitter[s * npix + q - p0];
                float w = filter_1d((float)dx + j.x - 0.5f, FILTER_RX) *
                          filter_1d((float)dy + j.y - 0.5f, FILTER_RY);
                float4 v = L[s * npix + q - p0];
                if (w != 0.0f && !kahan_add(&sum, &c, (float4)(w * v.xyz, w)))
                    dropped += dx == 0 && dy == 0;
            }
        }
    }
#else
    (void)width, (void)height, (void)o0;
    for (int s = 0; s < ns; ++s) {
        float4 v = L[s * npix + i];
        if (!kahan_add(&sum, &c, (float4)(v.w * v.xyz, 0.0f))) /* v.w: the filter's weight */
            ++dropped;
    }
    sum.w = (float)ns;
#endif
    out[3 * i] = sum;
    out[3 * i + 1] = -c;
    out[3 * i + 2] = (float4)((float)dropped, 0.0f, 0.0f, 0.0f);
}

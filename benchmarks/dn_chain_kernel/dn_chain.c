#include <math.h>
#define CH 64
/* DN chain, fixed theta: forward over T steps, neurons in chunks whose state stays in L1 */
void dn_forward(const float* restrict syn, int constant, float* restrict spikes, float* restrict vout,
                long E, long T, long N, float d, float tv, float tu, float tr, float ts, float th) {
  for (long e = 0; e < E; ++e) {
    const float* x = syn + e * (constant ? N : T * N);
    float* oo = spikes + e * T * N; float* vo = vout + e * T * N;
    for (long i0 = 0; i0 < N; i0 += CH) {
      long m = N - i0 < CH ? N - i0 : CH;
      float c[CH] = {0}, v[CH] = {0}, u[CH] = {0}, o[CH] = {0};
      for (long t = 0; t < T; ++t) {
        const float* xt = x + (constant ? 0 : t * N) + i0;
        float* ot = oo + t * N + i0; float* vt = vo + t * N + i0;
        #pragma GCC ivdep
        for (long k = 0; k < m; ++k) {
          float cc = d * c[k] + xt[k];
          float vv = v[k] * (1.0f - o[k]) + o[k] * tr;
          float uu = u[k] + o[k] * ts;
          float dv = vv * vv - vv - uu + cc;
          float du = tv * vv - tu * uu;
          vv = vv + dv; uu = uu + du;
          float oc = vv > th ? 1.0f : 0.0f;
          c[k] = cc; v[k] = vv; u[k] = uu; o[k] = oc;
          ot[k] = oc; vt[k] = vv;
        }
      }
    }
  }
}

__attribute__((noinline)) static void bstep(long m, const float* restrict vt, const float* restrict gt, const float* restrict vp,
                         float rm, float* restrict gvr_n, float* restrict gur_n, float* restrict gc_n,
                         float* restrict acc, float d, float tv, float tu, float tr, float ts, float th, float win) {
  for (long k = 0; k < m; ++k) {
    float v = vt[k];
    float o = (float)(v > th);
    float a = v - th; float z = (float)((a < win) & (a > -win));
    float go = gt[k] + gvr_n[k] * (tr - v) + gur_n[k] * ts;
    float gv = go * z + gvr_n[k] * (1.0f - o);
    float gu = gur_n[k];
    float p = vp[k];
    float op = (float)(p > th);
    float vr = rm * (p * (1.0f - op) + op * tr);
    float gvr = gv * (2.0f * vr) + gu * tv;
    float gur = gu * (1.0f - tu) - gv;
    float gc = gv + d * gc_n[k];
    acc[k] = acc[k] + gc;
    gvr_n[k] = gvr; gur_n[k] = gur; gc_n[k] = gc;
  }
}
void dn_backward(const float* restrict gout, const float* restrict V, int constant, float* restrict gin,
                 long E, long T, long N, float d, float tv, float tu, float tr, float ts, float th, float win) {
  for (long e = 0; e < E; ++e) {
    const float* g = gout + e * T * N; const float* vvv = V + e * T * N;
    float* gi = gin + e * (constant ? N : T * N);
    for (long i0 = 0; i0 < N; i0 += CH) {
      long m = N - i0 < CH ? N - i0 : CH;
      float gvr_n[CH] = {0}, gur_n[CH] = {0}, gc_n[CH] = {0}, acc[CH] = {0};
      for (long t = T - 1; t >= 0; --t) {
        const float* vt = vvv + t * N + i0;
        bstep(m, vt, g + t * N + i0, t > 0 ? vt - N : vt, t > 0 ? 1.0f : 0.0f, gvr_n, gur_n, gc_n, acc,
              d, tv, tu, tr, ts, th, win);
        if (!constant) for (long k = 0; k < m; ++k) gi[t * N + i0 + k] = gc_n[k];
      }
      if (constant) for (long k = 0; k < m; ++k) gi[i0 + k] = acc[k];
    }
  }
}

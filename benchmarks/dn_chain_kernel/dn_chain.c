/* The fixed-theta 2nd-order dynamic neuron (DN) over T steps from zero state, forward and
 * backward: an experiment of the speed issue (benchmarks/results/history/2026-12-16.md, 'A first neuron-chain kernel'), built
 * and called by chain_op.py. Algorithm 1 lines 7-14 per step:
 *   C_t = d C_{t-1} + x_t
 *   V_r = V_{t-1} (1 - O_{t-1}) + O_{t-1} theta_r,   U_r = U_{t-1} + O_{t-1} theta_s
 *   V_t = V_r + (V_r^2 - V_r - U_r + C_t)            (Eq. 7)
 *   U_t = U_r + (theta_v V_r - theta_u U_r)          (Eq. 8)
 *   O_t = V_t > V_th
 * with the rectangular pseudo-gradient dO/dV = 1[|V - V_th| < window] (Eq. 9) backward.
 *
 * Layout: E independent blocks (the seeds), each of M = batch x neurons contiguous elements per
 * step. The input is x[e][m] (one input for every step, `constant`) or x[e][t][m]; spikes and
 * gradients of the output are [e][t][m]; the input gradient has the input's shape (summed over
 * the steps when constant). Neurons are taken in chunks of CHUNK whose state stays in L1 over the
 * T steps, so that memory is touched only for the input, the spikes and the gradients: the forward
 * pass stores no state, and the backward pass recomputes the chunk's T voltages.
 *
 * Build with -ffp-contract=off: each operation is rounded as in the step-by-step PyTorch loop, so
 * the spikes are bitwise those of mdcsan.neurons.dn_step. */
#include <math.h>
#include <stdlib.h>

#define CHUNK 64

typedef struct {
  float d, tv, tu, tr, ts, th, win;
} dn_params;

static void params_from(const float* p, dn_params* q) {
  q->d = p[0]; q->tv = p[1]; q->tu = p[2]; q->tr = p[3]; q->ts = p[4]; q->th = p[5]; q->win = p[6];
}

/* T steps of m <= CHUNK neurons; the voltage of step t goes to v[t * CHUNK + k] when v is given,
 * the spikes of step t to out[t * stride + k] when out is given. */
static void chunk_forward(const float* restrict x, long x_step, long m, long T, const dn_params* p,
                          float* restrict out, long stride, float* restrict v) {
  float c[CHUNK] = {0}, vs[CHUNK] = {0}, u[CHUNK] = {0}, o[CHUNK] = {0};
  for (long t = 0; t < T; ++t) {
    const float* xt = x + t * x_step;
    for (long k = 0; k < m; ++k) {
      float cc = p->d * c[k] + xt[k];
      float vr = vs[k] * (1.0f - o[k]) + o[k] * p->tr;
      float ur = u[k] + o[k] * p->ts;
      float dv = vr * vr - vr - ur + cc;
      float du = p->tv * vr - p->tu * ur;
      float vv = vr + dv;
      float oo = vv > p->th ? 1.0f : 0.0f;
      c[k] = cc; vs[k] = vv; u[k] = ur + du; o[k] = oo;
      if (out) out[t * stride + k] = oo;
      if (v) v[t * CHUNK + k] = vv;
    }
  }
}

void dn_chain_forward(const float* restrict x, int constant, float* restrict spikes, long E, long T, long M,
                      const float* params) {
  dn_params p;
  params_from(params, &p);
  for (long e = 0; e < E; ++e) {
    const float* xe = x + e * (constant ? M : T * M);
    float* se = spikes + e * T * M;
    for (long i = 0; i < M; i += CHUNK) {
      long m = M - i < CHUNK ? M - i : CHUNK;
      chunk_forward(xe + i, constant ? 0 : M, m, T, &p, se + i, M, NULL);
    }
  }
}

/* The reverse-time adjoint recursion of the step above (the same as mdcsan.neurons' hand-derived
 * backward with a fixed theta): g holds dL/dO_t at [t][m], gin receives dL/dx. Branch-free inner
 * loops, so that they vectorise: the chunk's voltages and spikes sit in v and o with a zero row
 * (the initial state) in front, so row t holds step t-1. */
void dn_chain_backward(const float* restrict x, const float* restrict g, int constant, float* restrict gin,
                       long E, long T, long M, const float* params) {
  dn_params p;
  params_from(params, &p);
  float* v = calloc((size_t)((T + 1) * CHUNK), sizeof(float));
  float* o = calloc((size_t)((T + 1) * CHUNK), sizeof(float));
  for (long e = 0; e < E; ++e) {
    const float* xe = x + e * (constant ? M : T * M);
    const float* ge = g + e * T * M;
    float* gie = gin + e * (constant ? M : T * M);
    for (long i = 0; i < M; i += CHUNK) {
      long m = M - i < CHUNK ? M - i : CHUNK;
      chunk_forward(xe + i, constant ? 0 : M, m, T, &p, o + CHUNK, CHUNK, v + CHUNK);
      /* adjoints of step t+1's V_r, U_r and C; the input gradient summed over steps */
      float gvr_n[CHUNK] = {0}, gur_n[CHUNK] = {0}, gc_n[CHUNK] = {0}, acc[CHUNK] = {0};
      for (long t = T - 1; t >= 0; --t) {
        const float* vt = v + (t + 1) * CHUNK;
        const float* ot = o + (t + 1) * CHUNK;
        const float* vp = v + t * CHUNK;
        const float* op = o + t * CHUNK;
        const float* gt = ge + t * M + i;
        for (long k = 0; k < m; ++k) {
          float vv = vt[k];
          float z = fabsf(vv - p.th) < p.win ? 1.0f : 0.0f;
          /* O_t, V_t, U_t feed step t+1's reset */
          float go = gt[k] + gvr_n[k] * (p.tr - vv) + gur_n[k] * p.ts;
          float gv = go * z + gvr_n[k] * (1.0f - ot[k]);
          float gu = gur_n[k];
          float vr = vp[k] * (1.0f - op[k]) + op[k] * p.tr;
          gc_n[k] = gv + p.d * gc_n[k];
          gvr_n[k] = gv * (2.0f * vr) + gu * p.tv;
          gur_n[k] = gu * (1.0f - p.tu) - gv;
        }
        if (constant) {
          for (long k = 0; k < m; ++k) acc[k] += gc_n[k];
        } else {
          for (long k = 0; k < m; ++k) gie[t * M + i + k] = gc_n[k];
        }
      }
      if (constant) for (long k = 0; k < m; ++k) gie[i + k] = acc[k];
    }
  }
  free(v);
  free(o);
}

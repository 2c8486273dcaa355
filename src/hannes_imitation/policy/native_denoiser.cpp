// The whole reverse diffusion of hannes-imitation's ConditionalUnet1D, batch items one after
// the other, activations as [time][channel] rows. Weights arrive flattened in the order this
// code reads them (native_denoiser.py: _native_weights); the FiLM terms and the sampler's
// coefficients are precomputed in Python. Single-threaded: the work is ~1 MFLOP per step.
#include <cmath>
#include <cstring>
#include <vector>

namespace {

struct Reader {
  const float* p;
  const float* take(long n) { const float* q = p; p += n; return q; }
};

// y[to][co] = b[co] + sum_{ci,k} x[to * stride + k - pad][ci] * w[(ci * K + k) * co_n + co].
// At batch 1 the loop is bound by streaming the U-Net's 3.9 MB of weights, not by arithmetic.
void conv(const float* __restrict__ x, int t_in, int ci_n, const float* __restrict__ w,
          const float* __restrict__ b, int co_n, int K, int stride, int pad, float* __restrict__ y,
          int t_out) {
  for (int t = 0; t < t_out; ++t) {
    float* __restrict__ yt = y + (long)t * co_n;
    for (int co = 0; co < co_n; ++co) yt[co] = b[co];
    for (int k = 0; k < K; ++k) {
      const int ts = t * stride + k - pad;
      if (ts < 0 || ts >= t_in) continue;
      const float* xt = x + (long)ts * ci_n;
      for (int ci = 0; ci < ci_n; ++ci) {
        const float xv = xt[ci];
        const float* __restrict__ wr = w + ((long)ci * K + k) * co_n;
        for (int co = 0; co < co_n; ++co) yt[co] += xv * wr[co];
      }
    }
  }
}

// ConvTranspose1d: y[ti * stride - pad + k][co] += x[ti][ci] * w[(ci * K + k) * co_n + co]
void conv_transpose(const float* __restrict__ x, int t_in, int ci_n,
                    const float* __restrict__ w, const float* __restrict__ b, int co_n, int K,
                    int stride, int pad, float* __restrict__ y, int t_out) {
  for (int t = 0; t < t_out; ++t)
    for (int co = 0; co < co_n; ++co) y[(long)t * co_n + co] = b[co];
  for (int ti = 0; ti < t_in; ++ti) {
    const float* xt = x + (long)ti * ci_n;
    for (int k = 0; k < K; ++k) {
      const int to = ti * stride - pad + k;
      if (to < 0 || to >= t_out) continue;
      float* __restrict__ yt = y + (long)to * co_n;
      for (int ci = 0; ci < ci_n; ++ci) {
        const float xv = xt[ci];
        const float* __restrict__ wr = w + ((long)ci * K + k) * co_n;
        for (int co = 0; co < co_n; ++co) yt[co] += xv * wr[co];
      }
    }
  }
}

// x * tanh(softplus(x)) with one exp: tanh(log(1 + e)) = (e^2 + 2e) / (e^2 + 2e + 2), e = exp(x);
// above 20, softplus(x) = x (torch's threshold) and tanh(x) rounds to 1.
inline float mish(float v) {
  if (v > 20.f) return v;
  const float e = std::exp(v);
  const float n = e * (e + 2.f);
  return v * n / (n + 2.f);
}

// GroupNorm (biased variance, eps 1e-5, affine), then Mish, in place on h[T][C]: statistics
// per channel, then per group (two passes, double), then one vectorizable pass per row.
void group_norm_mish(float* __restrict__ h, int T, int C, int G, const float* __restrict__ gamma,
                     const float* __restrict__ beta) {
  constexpr int CMAX = 1024;
  float scale[CMAX], shift[CMAX];
  double mean_c[CMAX];
  const int cg = C / G;
  const double n = (double)T * cg;
  for (int c = 0; c < C; ++c) mean_c[c] = 0.0;
  for (int t = 0; t < T; ++t)
    for (int c = 0; c < C; ++c) mean_c[c] += h[(long)t * C + c];
  for (int g = 0; g < G; ++g) {
    double sum = 0.0;
    for (int c = g * cg; c < (g + 1) * cg; ++c) sum += mean_c[c];
    const double mean = sum / n;
    double sq = 0.0;
    for (int t = 0; t < T; ++t)
      for (int c = g * cg; c < (g + 1) * cg; ++c) {
        const double d = h[(long)t * C + c] - mean;
        sq += d * d;
      }
    const double rstd = 1.0 / std::sqrt(sq / n + 1e-5);
    for (int c = g * cg; c < (g + 1) * cg; ++c) {
      scale[c] = (float)(rstd * gamma[c]);
      shift[c] = (float)(beta[c] - mean * rstd * gamma[c]);
    }
  }
  for (int t = 0; t < T; ++t) {
    float* __restrict__ row = h + (long)t * C;
    for (int c = 0; c < C; ++c) row[c] = mish(row[c] * scale[c] + shift[c]);
  }
}

struct Net {
  const float* weights;
  const int* dims;
  int levels, input_dim, horizon, K, G, scaled;
  std::vector<float> a, b, h, tmp, cat;
  std::vector<std::vector<float>> skips;
};

// ConditionalResidualBlock1D: x[T][ci] -> out[T][co]; `film` advances past this block's terms.
void res_block(Net& n, Reader& r, const float* x, int T, int ci, int co, const float*& film,
               float* out) {
  const int K = n.K;
  const float* w1 = r.take((long)ci * K * co);
  const float* b1 = r.take(co);
  const float* g1 = r.take(co);
  const float* e1 = r.take(co);
  const float* w2 = r.take((long)co * K * co);
  const float* b2 = r.take(co);
  const float* g2 = r.take(co);
  const float* e2 = r.take(co);
  float* h = n.h.data();
  float* tmp = n.tmp.data();
  conv(x, T, ci, w1, b1, co, K, 1, K / 2, h, T);
  group_norm_mish(h, T, co, n.G, g1, e1);
  if (n.scaled) {
    for (int t = 0; t < T; ++t)
      for (int c = 0; c < co; ++c) {
        float& v = h[(long)t * co + c];
        v = film[c] * v + film[co + c];
      }
    film += 2 * co;
  } else {
    for (int t = 0; t < T; ++t)
      for (int c = 0; c < co; ++c) h[(long)t * co + c] += film[c];
    film += co;
  }
  conv(h, T, co, w2, b2, co, K, 1, K / 2, tmp, T);
  group_norm_mish(tmp, T, co, n.G, g2, e2);
  if (ci != co) {
    const float* wr = r.take((long)ci * co);
    const float* br = r.take(co);
    conv(x, T, ci, wr, br, co, 1, 1, 0, out, T);
    for (long i = 0; i < (long)T * co; ++i) out[i] += tmp[i];
  } else {
    for (long i = 0; i < (long)T * co; ++i) out[i] = tmp[i] + x[i];
  }
}

// One U-Net call: sample[T][input_dim] -> eps[T][input_dim]; returns the weights read.
long unet(Net& n, const float* sample, const float* film, float* eps) {
  Reader r{n.weights};
  float* x = n.a.data();
  float* y = n.b.data();
  int T = n.horizon, C = n.input_dim;
  std::memcpy(x, sample, sizeof(float) * T * C);
  for (int l = 0; l < n.levels; ++l) {
    const int co = n.dims[l];
    res_block(n, r, x, T, C, co, film, y);
    res_block(n, r, y, T, co, co, film, x);
    C = co;
    std::memcpy(n.skips[l].data(), x, sizeof(float) * T * C);
    if (l < n.levels - 1) {  // Conv1d(C, C, 3, stride 2, pad 1)
      const float* w = r.take((long)C * 3 * C);
      const float* b = r.take(C);
      const int t_out = (T - 1) / 2 + 1;
      conv(x, T, C, w, b, C, 3, 2, 1, y, t_out);
      T = t_out;
      std::swap(x, y);
    }
  }
  for (int m = 0; m < 2; ++m) {
    res_block(n, r, x, T, C, C, film, y);
    std::swap(x, y);
  }
  for (int l = n.levels - 2; l >= 0; --l) {  // up: (c_in, c_out) = (dims[l], dims[l + 1])
    const int c_in = n.dims[l], c_out = n.dims[l + 1];
    const float* skip = n.skips[l + 1].data();
    float* cat = n.cat.data();
    for (int t = 0; t < T; ++t) {
      std::memcpy(cat + (long)t * 2 * c_out, x + (long)t * C, sizeof(float) * C);
      std::memcpy(cat + (long)t * 2 * c_out + C, skip + (long)t * c_out, sizeof(float) * c_out);
    }
    res_block(n, r, cat, T, 2 * c_out, c_in, film, x);
    res_block(n, r, x, T, c_in, c_in, film, y);
    C = c_in;
    const float* w = r.take((long)C * 4 * C);  // ConvTranspose1d(C, C, 4, stride 2, pad 1)
    const float* b = r.take(C);
    conv_transpose(y, T, C, w, b, C, 4, 2, 1, x, 2 * T);
    T = 2 * T;
  }
  const float* w = r.take((long)C * n.K * C);  // final Conv1dBlock, then Conv1d(C, input, 1)
  const float* b = r.take(C);
  const float* g = r.take(C);
  const float* e = r.take(C);
  conv(x, T, C, w, b, C, n.K, 1, n.K / 2, y, T);
  group_norm_mish(y, T, C, n.G, g, e);
  const float* wf = r.take((long)C * n.input_dim);
  const float* bf = r.take(n.input_dim);
  conv(y, T, C, wf, bf, n.input_dim, 1, 1, 0, eps, T);
  return r.p - n.weights;
}

}  // namespace

// coef: steps x 6 = (x0_x, x0_m, prev_x0, prev_x, prev_m, noise_std); clip < 0: no clipping.
// noise: draws x batch x horizon x input_dim; out: batch x horizon x input_dim.
// Returns 0; 1 when the noise has too few draws; 2 when `weights` is not n_weights long; 3 when
// a level has more than 1024 channels.
extern "C" int hannes_denoise(const float* weights, long n_weights, const int* dims, int levels,
                              int input_dim,
                              int horizon, int kernel, int groups, int scaled, int steps,
                              int film_size, const float* film_cond, const float* film_step,
                              const float* coef, float clip, const float* noise, int draws,
                              int batch, float* out) {
  Net n;
  n.weights = weights;
  n.dims = dims;
  n.levels = levels;
  n.input_dim = input_dim;
  n.horizon = horizon;
  n.K = kernel;
  n.G = groups;
  n.scaled = scaled;
  int cmax = input_dim;
  for (int l = 0; l < levels; ++l) {
    if (dims[l] > 1024) return 3;
    cmax = dims[l] * 2 > cmax ? dims[l] * 2 : cmax;
  }
  const long size = (long)horizon * cmax;
  n.a.assign(size, 0.f);
  n.b.assign(size, 0.f);
  n.h.assign(size, 0.f);
  n.tmp.assign(size, 0.f);
  n.cat.assign(size, 0.f);
  n.skips.assign(levels, std::vector<float>(size, 0.f));
  const long chunk = (long)horizon * input_dim;
  std::vector<float> film(film_size), eps(chunk), x0(chunk);
  for (int bi = 0; bi < batch; ++bi) {
    float* x = out + bi * chunk;
    std::memcpy(x, noise + bi * chunk, sizeof(float) * chunk);
    int drawn = 1;
    for (int k = 0; k < steps; ++k) {
      const float* fs = film_step + (long)k * film_size;
      const float* fc = film_cond + (long)bi * film_size;
      for (int i = 0; i < film_size; ++i) film[i] = fc[i] + fs[i];
      if (unet(n, x, film.data(), eps.data()) != n_weights) return 2;
      const float* c = coef + 6 * k;
      const float* z = nullptr;
      if (c[5] > 0.f) {
        if (drawn >= draws) return 1;
        z = noise + ((long)drawn * batch + bi) * chunk;
        ++drawn;
      }
      for (long i = 0; i < chunk; ++i) {
        float v = c[0] * x[i] + c[1] * eps[i];
        if (clip >= 0.f) v = v < -clip ? -clip : (v > clip ? clip : v);
        float nx = c[2] * v + c[3] * x[i] + c[4] * eps[i];
        if (z) nx += c[5] * z[i];
        x[i] = nx;
      }
    }
  }
  return 0;
}

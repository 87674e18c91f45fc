#include "core/util/simd.h"

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace rigloc {
namespace {

void DotProductsPortable(const float* query, const float* rows, size_t n, float* out) {
  for (size_t i = 0; i < n; ++i) {
    const float* row = rows + 128 * i;
    float sum[4] = {0, 0, 0, 0};
    for (int k = 0; k < 128; k += 4) {
      sum[0] += query[k] * row[k];
      sum[1] += query[k + 1] * row[k + 1];
      sum[2] += query[k + 2] * row[k + 2];
      sum[3] += query[k + 3] * row[k + 3];
    }
    out[i] = (sum[0] + sum[1]) + (sum[2] + sum[3]);
  }
}

void DotProductsI16Portable(const int16_t* query, const int16_t* rows, size_t n, int32_t* out) {
  for (size_t i = 0; i < n; ++i) {
    const int16_t* row = rows + 128 * i;
    int32_t sum = 0;
    for (int k = 0; k < 128; ++k) sum += static_cast<int32_t>(query[k]) * row[k];
    out[i] = sum;
  }
}

#if defined(__x86_64__)
__attribute__((target("avx2"))) inline __m256i RowDotI16(const __m256i* q, const int16_t* row) {
  __m256i a = _mm256_madd_epi16(q[0], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row)));
  __m256i b = _mm256_madd_epi16(q[1], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + 16)));
  for (int k = 2; k < 8; k += 2) {
    a = _mm256_add_epi32(a, _mm256_madd_epi16(q[k], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + 16 * k))));
    b = _mm256_add_epi32(b, _mm256_madd_epi16(q[k + 1], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(row + 16 * k + 16))));
  }
  return _mm256_add_epi32(a, b);
}

// Four rows at a time, their 8-lane sums reduced together with horizontal adds.
__attribute__((target("avx2"))) void DotProductsI16Avx2(const int16_t* query, const int16_t* rows,
                                                       size_t n, int32_t* out) {
  __m256i q[8];
  for (int k = 0; k < 8; ++k) q[k] = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(query + 16 * k));
  size_t i = 0;
  for (; i + 4 <= n; i += 4) {
    const int16_t* row = rows + 128 * i;
    const __m256i s01 = _mm256_hadd_epi32(RowDotI16(q, row), RowDotI16(q, row + 128));
    const __m256i s23 = _mm256_hadd_epi32(RowDotI16(q, row + 256), RowDotI16(q, row + 384));
    const __m256i s = _mm256_hadd_epi32(s01, s23);
    const __m128i total = _mm_add_epi32(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(out + i), total);
  }
  for (; i < n; ++i) {
    const __m256i v = RowDotI16(q, rows + 128 * i);
    __m128i sum = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
    sum = _mm_add_epi32(sum, _mm_shuffle_epi32(sum, 0x4E));
    sum = _mm_add_epi32(sum, _mm_shuffle_epi32(sum, 0xB1));
    out[i] = _mm_cvtsi128_si32(sum);
  }
}

__attribute__((target("avx2,fma"))) void DotProductsAvx2(const float* query, const float* rows,
                                                         size_t n, float* out) {
  __m256 q[16];
  for (int k = 0; k < 16; ++k) q[k] = _mm256_loadu_ps(query + 8 * k);
  for (size_t i = 0; i < n; ++i) {
    const float* row = rows + 128 * i;
    __m256 a = _mm256_mul_ps(q[0], _mm256_loadu_ps(row));
    __m256 b = _mm256_mul_ps(q[1], _mm256_loadu_ps(row + 8));
    for (int k = 2; k < 16; k += 2) {
      a = _mm256_fmadd_ps(q[k], _mm256_loadu_ps(row + 8 * k), a);
      b = _mm256_fmadd_ps(q[k + 1], _mm256_loadu_ps(row + 8 * k + 8), b);
    }
    const __m256 s = _mm256_add_ps(a, b);
    const __m128 low = _mm256_castps256_ps128(s), high = _mm256_extractf128_ps(s, 1);
    __m128 sum = _mm_add_ps(low, high);
    sum = _mm_add_ps(sum, _mm_movehl_ps(sum, sum));
    sum = _mm_add_ss(sum, _mm_shuffle_ps(sum, sum, 1));
    out[i] = _mm_cvtss_f32(sum);
  }
}
#endif

using Kernel = void (*)(const float*, const float*, size_t, float*);

Kernel SelectKernel() {
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return DotProductsAvx2;
#endif
  return DotProductsPortable;
}

const Kernel kKernel = SelectKernel();

using KernelI16 = void (*)(const int16_t*, const int16_t*, size_t, int32_t*);

KernelI16 SelectKernelI16() {
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2")) return DotProductsI16Avx2;
#endif
  return DotProductsI16Portable;
}

const KernelI16 kKernelI16 = SelectKernelI16();

}  // namespace

void DotProducts128(const float* query, const float* rows, size_t n, float* out) {
  kKernel(query, rows, n, out);
}

void DotProducts128I16(const int16_t* query, const int16_t* rows, size_t n, int32_t* out) {
  kKernelI16(query, rows, n, out);
}

bool HasAvx2Kernel() {
#if defined(__x86_64__)
  return kKernel == DotProductsAvx2;
#else
  return false;
#endif
}

}  // namespace rigloc

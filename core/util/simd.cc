#include "core/util/simd.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace rigloc {
namespace {

constexpr size_t kPairs = 64;                      // dimension pairs per 128-D vector
constexpr size_t kBlockValues = kPackedBlockRows * 128;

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

void PqDistanceTablePortable(const float* query, const float* transposed, const float* norms,
                             int num_subspaces, int sub_dim, float* table) {
  for (int m = 0; m < num_subspaces; ++m) {
    const float* x = query + m * sub_dim;
    float norm = 0;
    for (int i = 0; i < sub_dim; ++i) norm += x[i] * x[i];
    float* out = table + m * 256;
    for (int k = 0; k < 256; ++k) out[k] = norms[m * 256 + k];
    for (int i = 0; i < sub_dim; ++i) {
      const float* column = transposed + (static_cast<size_t>(m) * sub_dim + i) * 256;
      const float factor = -2.f * x[i];
      for (int k = 0; k < 256; ++k) out[k] += factor * column[k];
    }
    for (int k = 0; k < 256; ++k) out[k] += norm;
  }
}

inline int32_t Pair(const int16_t* query, size_t p) {
  int32_t pair;
  std::memcpy(&pair, query + 2 * p, sizeof(pair));
  return pair;
}

// One block against up to 4 queries; out[i] receives norms[j] - 2 dot for the block's 16 rows.
void PackedBlockPortable(const int16_t* const* queries, size_t m, const int16_t* block,
                         const int32_t* norms, int32_t* const* out) {
  // Each row's pair read as one 32-bit word and split with shifts, so that compilers vectorize
  // the 16 rows for the baseline instruction set.
  for (size_t i = 0; i < m; ++i) {
    int32_t sum[kPackedBlockRows] = {};
    for (size_t p = 0; p < kPairs; ++p) {
      const int32_t a = queries[i][2 * p], b = queries[i][2 * p + 1];
      int32_t words[kPackedBlockRows];
      std::memcpy(words, block + 2 * kPackedBlockRows * p, sizeof(words));
      for (size_t j = 0; j < kPackedBlockRows; ++j) {
        const int32_t low = static_cast<int32_t>(static_cast<uint32_t>(words[j]) << 16) >> 16;
        const int32_t high = words[j] >> 16;  // little-endian: the pair's second value
        sum[j] += a * low + b * high;
      }
    }
    for (size_t j = 0; j < kPackedBlockRows; ++j) out[i][j] = norms[j] - 2 * sum[j];
  }
}

size_t ArgMinPortable(const int32_t* values, size_t n) {
  size_t best = 0;
  for (size_t i = 1; i < n; ++i)
    if (values[i] < values[best]) best = i;
  return best;
}

// Inserts (values[i], i) into the sorted k best if it beats the k-th; returns the new k-th value.
inline int32_t InsertSmallest(const int32_t* values, int i, size_t k, int* best) {
  size_t slot = k - 1;
  const int32_t v = values[i];
  for (; slot > 0 && v < values[best[slot - 1]]; --slot) best[slot] = best[slot - 1];
  best[slot] = i;
  return values[best[k - 1]];
}

// The first k values, sorted; returns the k-th value.
inline int32_t FirstK(const int32_t* values, size_t k, int* best) {
  for (size_t i = 0; i < k; ++i) {
    size_t slot = i;
    for (; slot > 0 && values[static_cast<int>(i)] < values[best[slot - 1]]; --slot) best[slot] = best[slot - 1];
    best[slot] = static_cast<int>(i);
  }
  return values[best[k - 1]];
}

void SmallestKPortable(const int32_t* values, size_t n, size_t k, int* best) {
  int32_t threshold = FirstK(values, k, best);
  for (size_t i = k; i < n; ++i)
    if (values[i] < threshold) threshold = InsertSmallest(values, static_cast<int>(i), k, best);
}

void QuantizePortable(const float* values, size_t n, float scale, int16_t* out) {
  for (size_t i = 0; i < n; ++i) {
    const float v = values[i] > 0.f ? (values[i] < 255.f ? values[i] : 255.f) : 0.f;
    out[i] = static_cast<int16_t>(std::nearbyint(scale * v));
  }
}

#if defined(__x86_64__)
// SSE2 (every x86-64 CPU): four 4-lane quarters of the block, _mm_madd_epi16 as below.
void PackedBlockSse2(const int16_t* const* queries, size_t m, const int16_t* block,
                     const int32_t* norms, int32_t* const* out) {
  for (size_t i = 0; i < m; ++i) {
    __m128i sum[4] = {_mm_setzero_si128(), _mm_setzero_si128(), _mm_setzero_si128(), _mm_setzero_si128()};
    for (size_t p = 0; p < kPairs; ++p) {
      const int16_t* pairs = block + 2 * kPackedBlockRows * p;
      const __m128i q = _mm_set1_epi32(Pair(queries[i], p));
      for (int r = 0; r < 4; ++r)
        sum[r] = _mm_add_epi32(sum[r], _mm_madd_epi16(q, _mm_loadu_si128(reinterpret_cast<const __m128i*>(pairs + 8 * r))));
    }
    for (int r = 0; r < 4; ++r) {
      const __m128i n = _mm_loadu_si128(reinterpret_cast<const __m128i*>(norms + 4 * r));
      _mm_storeu_si128(reinterpret_cast<__m128i*>(out[i] + 4 * r), _mm_sub_epi32(n, _mm_add_epi32(sum[r], sum[r])));
    }
  }
}

// AVX2: two 8-lane halves of the block; _mm256_madd_epi16 of a broadcast pair gives the pair's
// contribution to 8 rows in int32.
template <size_t M>
__attribute__((target("avx2"))) inline void PackedBlockAvx2M(const int16_t* const* queries,
                                                             const int16_t* block,
                                                             const int32_t* norms,
                                                             int32_t* const* out) {
  __m256i low[M], high[M];
  for (size_t i = 0; i < M; ++i) low[i] = high[i] = _mm256_setzero_si256();
  for (size_t p = 0; p < kPairs; ++p) {
    const int16_t* pairs = block + 2 * kPackedBlockRows * p;
    const __m256i r0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(pairs));
    const __m256i r1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(pairs + 16));
    for (size_t i = 0; i < M; ++i) {
      const __m256i q = _mm256_set1_epi32(Pair(queries[i], p));
      low[i] = _mm256_add_epi32(low[i], _mm256_madd_epi16(q, r0));
      high[i] = _mm256_add_epi32(high[i], _mm256_madd_epi16(q, r1));
    }
  }
  const __m256i n0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(norms));
  const __m256i n1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(norms + 8));
  for (size_t i = 0; i < M; ++i) {
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out[i]), _mm256_sub_epi32(n0, _mm256_slli_epi32(low[i], 1)));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out[i] + 8), _mm256_sub_epi32(n1, _mm256_slli_epi32(high[i], 1)));
  }
}

__attribute__((target("avx2"))) void PackedBlockAvx2(const int16_t* const* queries, size_t m,
                                                     const int16_t* block, const int32_t* norms,
                                                     int32_t* const* out) {
  switch (m) {
    case 4: PackedBlockAvx2M<4>(queries, block, norms, out); break;
    case 3: PackedBlockAvx2M<3>(queries, block, norms, out); break;
    case 2: PackedBlockAvx2M<2>(queries, block, norms, out); break;
    default: PackedBlockAvx2M<1>(queries, block, norms, out); break;
  }
}

__attribute__((target("avx2"))) size_t ArgMinAvx2(const int32_t* values, size_t n) {
  size_t i = 0;
  __m256i low = _mm256_set1_epi32(INT32_MAX);
  for (; i + 8 <= n; i += 8) low = _mm256_min_epi32(low, _mm256_loadu_si256(reinterpret_cast<const __m256i*>(values + i)));
  __m128i m4 = _mm_min_epi32(_mm256_castsi256_si128(low), _mm256_extracti128_si256(low, 1));
  m4 = _mm_min_epi32(m4, _mm_shuffle_epi32(m4, 0x4E));
  m4 = _mm_min_epi32(m4, _mm_shuffle_epi32(m4, 0xB1));
  int32_t best = _mm_cvtsi128_si32(m4);
  for (size_t k = i; k < n; ++k) best = values[k] < best ? values[k] : best;
  // The first index of the minimum, eight at a time (a scalar scan mispredicted at its end).
  const __m256i target = _mm256_set1_epi32(best);
  size_t k = 0;
  for (; k + 8 <= n; k += 8) {
    const unsigned mask = static_cast<unsigned>(_mm256_movemask_ps(_mm256_castsi256_ps(
        _mm256_cmpeq_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(values + k)), target))));
    if (mask != 0) return k + __builtin_ctz(mask);
  }
  while (values[k] != best) ++k;
  return k;
}

// Eight values compared with the current k-th at once; only the lanes below it are inserted
// (in index order, each against the threshold as it tightens).
__attribute__((target("avx2"))) void SmallestKAvx2(const int32_t* values, size_t n, size_t k,
                                                   int* best) {
  int32_t threshold = FirstK(values, k, best);
  size_t i = k;
  for (; i + 8 <= n; i += 8) {
    const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(values + i));
    unsigned mask = static_cast<unsigned>(
        _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(threshold), v))));
    while (mask != 0) {
      const int lane = __builtin_ctz(mask);
      mask &= mask - 1;
      const int index = static_cast<int>(i) + lane;
      if (values[index] < threshold) threshold = InsertSmallest(values, index, k, best);
    }
  }
  for (; i < n; ++i)
    if (values[i] < threshold) threshold = InsertSmallest(values, static_cast<int>(i), k, best);
}

// GCC 12's AVX-512 intrinsics pass _mm512_undefined_epi32() as the unused merge source, which
// -Wmaybe-uninitialized reports as a use of an uninitialized value: a known false positive.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
// AVX-512: the 16 lane minimums are 16 of the values, so their k-th smallest bounds the k-th
// smallest of all from above; only the (few) values at or below it are ranked.
__attribute__((target("avx512f"))) void SmallestKAvx512(const int32_t* values, size_t n, size_t k,
                                                       int* best) {
  if (n < 32 || k > 16) {
    SmallestKAvx2(values, n, k, best);
    return;
  }
  __m512i low = _mm512_set1_epi32(INT32_MAX);
  size_t i = 0;
  for (; i + 16 <= n; i += 16) low = _mm512_min_epi32(low, _mm512_loadu_si512(values + i));
  alignas(64) int32_t lanes[16];
  _mm512_store_si512(lanes, low);
  for (; i < n; ++i) lanes[i % 16] = values[i] < lanes[i % 16] ? values[i] : lanes[i % 16];
  // The k-th smallest lane minimum bounds the k smallest values: k horizontal minima, each
  // lane taken out once it was used (k is small: 3-4 coarse cells).
  low = _mm512_load_si512(lanes);
  int32_t kth = INT32_MAX;
  for (size_t round = 0; round < k; ++round) {
    kth = _mm512_reduce_min_epi32(low);
    const __mmask16 at = _mm512_cmpeq_epi32_mask(low, _mm512_set1_epi32(kth));
    low = _mm512_mask_mov_epi32(low, static_cast<__mmask16>(at & -at), _mm512_set1_epi32(INT32_MAX));
  }
  lanes[k - 1] = kth;
  const __m512i bound = _mm512_set1_epi32(kth);
  // Candidates in index order, then ranked by (value, index).
  int candidates[64];
  size_t count = 0;
  for (i = 0; i + 16 <= n; i += 16) {
    __mmask16 mask = _mm512_cmple_epi32_mask(_mm512_loadu_si512(values + i), bound);
    while (mask != 0 && count < 64) {
      candidates[count++] = static_cast<int>(i) + __builtin_ctz(mask);
      mask &= static_cast<__mmask16>(mask - 1);
    }
  }
  for (; i < n && count < 64; ++i)
    if (values[i] <= lanes[k - 1]) candidates[count++] = static_cast<int>(i);
  if (count >= 64) {  // many ties at the bound: rank everything
    SmallestKAvx2(values, n, k, best);
    return;
  }
  // The k best of the few candidates by (value, index): selection, k passes.
  for (size_t rank = 0; rank < k; ++rank) {
    size_t pick = rank;
    for (size_t c = rank + 1; c < count; ++c) {
      const int a = candidates[c], b = candidates[pick];
      if (values[a] < values[b] || (values[a] == values[b] && a < b)) pick = c;
    }
    std::swap(candidates[rank], candidates[pick]);
    best[rank] = candidates[rank];
  }
}
#pragma GCC diagnostic pop

__attribute__((target("avx2"))) void QuantizeAvx2(const float* values, size_t n, float scale,
                                                  int16_t* out) {
  const __m256 zero = _mm256_setzero_ps(), top = _mm256_set1_ps(255.f), s = _mm256_set1_ps(scale);
  size_t i = 0;
  for (; i + 16 <= n; i += 16) {
    // max(v, 0) returns 0 for NaN (the second operand), as the portable loop does.
    const __m256 a = _mm256_min_ps(_mm256_max_ps(_mm256_loadu_ps(values + i), zero), top);
    const __m256 b = _mm256_min_ps(_mm256_max_ps(_mm256_loadu_ps(values + i + 8), zero), top);
    const __m256i packed = _mm256_packs_epi32(_mm256_cvtps_epi32(_mm256_mul_ps(a, s)),
                                              _mm256_cvtps_epi32(_mm256_mul_ps(b, s)));
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(out + i), _mm256_permute4x64_epi64(packed, 0xD8));
  }
  QuantizePortable(values + i, n - i, scale, out + i);
}

// AVX-512 VNNI: one 16-lane _mm512_dpwssd_epi32 per pair, block and query. Two blocks and four
// queries per step: 6 loads (2 row vectors, 4 query-pair broadcasts) feed 8 multiply-adds in 8
// independent chains, which hide the instruction's latency. Named accumulators, not arrays
// (GCC 12 copies array accumulators between registers every iteration).
__attribute__((target("avx512f,avx512vnni"))) void PackedBlocksAvx512TwoFour(
    const int16_t* const* queries, const int16_t* block, const int32_t* norms, int32_t* const* out) {
  __m512i a0 = _mm512_setzero_si512(), a1 = a0, a2 = a0, a3 = a0, b0 = a0, b1 = a0, b2 = a0, b3 = a0;
  const int16_t *q0 = queries[0], *q1 = queries[1], *q2 = queries[2], *q3 = queries[3];
  const int16_t* next = block + kBlockValues;
#pragma GCC unroll 4
  for (size_t p = 0; p < kPairs; ++p) {
    const __m512i r = _mm512_loadu_si512(block + 2 * kPackedBlockRows * p);
    const __m512i s = _mm512_loadu_si512(next + 2 * kPackedBlockRows * p);
    const __m512i p0 = _mm512_set1_epi32(Pair(q0, p)), p1 = _mm512_set1_epi32(Pair(q1, p));
    const __m512i p2 = _mm512_set1_epi32(Pair(q2, p)), p3 = _mm512_set1_epi32(Pair(q3, p));
    a0 = _mm512_dpwssd_epi32(a0, r, p0);
    b0 = _mm512_dpwssd_epi32(b0, s, p0);
    a1 = _mm512_dpwssd_epi32(a1, r, p1);
    b1 = _mm512_dpwssd_epi32(b1, s, p1);
    a2 = _mm512_dpwssd_epi32(a2, r, p2);
    b2 = _mm512_dpwssd_epi32(b2, s, p2);
    a3 = _mm512_dpwssd_epi32(a3, r, p3);
    b3 = _mm512_dpwssd_epi32(b3, s, p3);
  }
  const __m512i n = _mm512_loadu_si512(norms), m = _mm512_loadu_si512(norms + kPackedBlockRows);
  _mm512_storeu_si512(out[0], _mm512_sub_epi32(n, _mm512_add_epi32(a0, a0)));
  _mm512_storeu_si512(out[1], _mm512_sub_epi32(n, _mm512_add_epi32(a1, a1)));
  _mm512_storeu_si512(out[2], _mm512_sub_epi32(n, _mm512_add_epi32(a2, a2)));
  _mm512_storeu_si512(out[3], _mm512_sub_epi32(n, _mm512_add_epi32(a3, a3)));
  _mm512_storeu_si512(out[0] + kPackedBlockRows, _mm512_sub_epi32(m, _mm512_add_epi32(b0, b0)));
  _mm512_storeu_si512(out[1] + kPackedBlockRows, _mm512_sub_epi32(m, _mm512_add_epi32(b1, b1)));
  _mm512_storeu_si512(out[2] + kPackedBlockRows, _mm512_sub_epi32(m, _mm512_add_epi32(b2, b2)));
  _mm512_storeu_si512(out[3] + kPackedBlockRows, _mm512_sub_epi32(m, _mm512_add_epi32(b3, b3)));
}

// Three blocks and four queries: 7 loads feed 12 multiply-adds in 12 chains (a robotcar cell of
// ~45 words is three blocks; the coarse level is a multiple of them).
__attribute__((target("avx512f,avx512vnni"))) void PackedBlocksAvx512ThreeFour(
    const int16_t* const* queries, const int16_t* block, const int32_t* norms, int32_t* const* out) {
  __m512i a0 = _mm512_setzero_si512(), a1 = a0, a2 = a0, a3 = a0;
  __m512i b0 = a0, b1 = a0, b2 = a0, b3 = a0, c0 = a0, c1 = a0, c2 = a0, c3 = a0;
  const int16_t *q0 = queries[0], *q1 = queries[1], *q2 = queries[2], *q3 = queries[3];
  const int16_t* second = block + kBlockValues;
  const int16_t* third = block + 2 * kBlockValues;
#pragma GCC unroll 2
  for (size_t p = 0; p < kPairs; ++p) {
    const __m512i r = _mm512_loadu_si512(block + 2 * kPackedBlockRows * p);
    const __m512i s = _mm512_loadu_si512(second + 2 * kPackedBlockRows * p);
    const __m512i t = _mm512_loadu_si512(third + 2 * kPackedBlockRows * p);
    const __m512i p0 = _mm512_set1_epi32(Pair(q0, p)), p1 = _mm512_set1_epi32(Pair(q1, p));
    const __m512i p2 = _mm512_set1_epi32(Pair(q2, p)), p3 = _mm512_set1_epi32(Pair(q3, p));
    a0 = _mm512_dpwssd_epi32(a0, r, p0);
    b0 = _mm512_dpwssd_epi32(b0, s, p0);
    c0 = _mm512_dpwssd_epi32(c0, t, p0);
    a1 = _mm512_dpwssd_epi32(a1, r, p1);
    b1 = _mm512_dpwssd_epi32(b1, s, p1);
    c1 = _mm512_dpwssd_epi32(c1, t, p1);
    a2 = _mm512_dpwssd_epi32(a2, r, p2);
    b2 = _mm512_dpwssd_epi32(b2, s, p2);
    c2 = _mm512_dpwssd_epi32(c2, t, p2);
    a3 = _mm512_dpwssd_epi32(a3, r, p3);
    b3 = _mm512_dpwssd_epi32(b3, s, p3);
    c3 = _mm512_dpwssd_epi32(c3, t, p3);
  }
  const __m512i n = _mm512_loadu_si512(norms), m = _mm512_loadu_si512(norms + kPackedBlockRows),
                o = _mm512_loadu_si512(norms + 2 * kPackedBlockRows);
  const __m512i* acc[4][3] = {{&a0, &b0, &c0}, {&a1, &b1, &c1}, {&a2, &b2, &c2}, {&a3, &b3, &c3}};
  for (int i = 0; i < 4; ++i) {
    _mm512_storeu_si512(out[i], _mm512_sub_epi32(n, _mm512_add_epi32(*acc[i][0], *acc[i][0])));
    _mm512_storeu_si512(out[i] + kPackedBlockRows, _mm512_sub_epi32(m, _mm512_add_epi32(*acc[i][1], *acc[i][1])));
    _mm512_storeu_si512(out[i] + 2 * kPackedBlockRows, _mm512_sub_epi32(o, _mm512_add_epi32(*acc[i][2], *acc[i][2])));
  }
}

// One block and four queries (a cell's odd last block): 5 loads per 4 multiply-adds, even and
// odd pairs apart for 8 chains.
__attribute__((target("avx512f,avx512vnni"))) void PackedBlockAvx512OneFour(
    const int16_t* const* queries, const int16_t* block, const int32_t* norms, int32_t* const* out) {
  __m512i a0 = _mm512_setzero_si512(), a1 = a0, a2 = a0, a3 = a0, b0 = a0, b1 = a0, b2 = a0, b3 = a0;
  const int16_t *q0 = queries[0], *q1 = queries[1], *q2 = queries[2], *q3 = queries[3];
#pragma GCC unroll 4
  for (size_t p = 0; p < kPairs; p += 2) {
    const __m512i r = _mm512_loadu_si512(block + 2 * kPackedBlockRows * p);
    const __m512i s = _mm512_loadu_si512(block + 2 * kPackedBlockRows * (p + 1));
    a0 = _mm512_dpwssd_epi32(a0, r, _mm512_set1_epi32(Pair(q0, p)));
    b0 = _mm512_dpwssd_epi32(b0, s, _mm512_set1_epi32(Pair(q0, p + 1)));
    a1 = _mm512_dpwssd_epi32(a1, r, _mm512_set1_epi32(Pair(q1, p)));
    b1 = _mm512_dpwssd_epi32(b1, s, _mm512_set1_epi32(Pair(q1, p + 1)));
    a2 = _mm512_dpwssd_epi32(a2, r, _mm512_set1_epi32(Pair(q2, p)));
    b2 = _mm512_dpwssd_epi32(b2, s, _mm512_set1_epi32(Pair(q2, p + 1)));
    a3 = _mm512_dpwssd_epi32(a3, r, _mm512_set1_epi32(Pair(q3, p)));
    b3 = _mm512_dpwssd_epi32(b3, s, _mm512_set1_epi32(Pair(q3, p + 1)));
  }
  const __m512i n = _mm512_loadu_si512(norms);
  a0 = _mm512_add_epi32(a0, b0);
  a1 = _mm512_add_epi32(a1, b1);
  a2 = _mm512_add_epi32(a2, b2);
  a3 = _mm512_add_epi32(a3, b3);
  _mm512_storeu_si512(out[0], _mm512_sub_epi32(n, _mm512_add_epi32(a0, a0)));
  _mm512_storeu_si512(out[1], _mm512_sub_epi32(n, _mm512_add_epi32(a1, a1)));
  _mm512_storeu_si512(out[2], _mm512_sub_epi32(n, _mm512_add_epi32(a2, a2)));
  _mm512_storeu_si512(out[3], _mm512_sub_epi32(n, _mm512_add_epi32(a3, a3)));
}

__attribute__((target("avx512f,avx512vnni"))) void PackedBlockAvx512One(const int16_t* query,
                                                                       const int16_t* block,
                                                                       const int32_t* norms,
                                                                       int32_t* out) {
  __m512i a = _mm512_setzero_si512(), b = a, c = a, d = a;
  for (size_t p = 0; p < kPairs; p += 4) {
    a = _mm512_dpwssd_epi32(a, _mm512_loadu_si512(block + 2 * kPackedBlockRows * p), _mm512_set1_epi32(Pair(query, p)));
    b = _mm512_dpwssd_epi32(b, _mm512_loadu_si512(block + 2 * kPackedBlockRows * (p + 1)), _mm512_set1_epi32(Pair(query, p + 1)));
    c = _mm512_dpwssd_epi32(c, _mm512_loadu_si512(block + 2 * kPackedBlockRows * (p + 2)), _mm512_set1_epi32(Pair(query, p + 2)));
    d = _mm512_dpwssd_epi32(d, _mm512_loadu_si512(block + 2 * kPackedBlockRows * (p + 3)), _mm512_set1_epi32(Pair(query, p + 3)));
  }
  const __m512i sum = _mm512_add_epi32(_mm512_add_epi32(a, b), _mm512_add_epi32(c, d));
  _mm512_storeu_si512(out, _mm512_sub_epi32(_mm512_loadu_si512(norms), _mm512_add_epi32(sum, sum)));
}

// Up to 4 queries against `blocks` blocks; out[i] + 16 b receives block b for query i.
__attribute__((target("avx512f,avx512vnni"))) void PackedBlocksAvx512(
    const int16_t* const* queries, size_t m, const int16_t* packed, const int32_t* norms,
    size_t blocks, int32_t* const* out) {
  size_t b = 0;
  if (m == 4) {
    for (; b + 3 <= blocks; b += 3) {
      int32_t* const shifted[4] = {out[0] + b * kPackedBlockRows, out[1] + b * kPackedBlockRows,
                                   out[2] + b * kPackedBlockRows, out[3] + b * kPackedBlockRows};
      PackedBlocksAvx512ThreeFour(queries, packed + b * kBlockValues, norms + b * kPackedBlockRows, shifted);
    }
    for (; b + 2 <= blocks; b += 2) {
      int32_t* const shifted[4] = {out[0] + b * kPackedBlockRows, out[1] + b * kPackedBlockRows,
                                   out[2] + b * kPackedBlockRows, out[3] + b * kPackedBlockRows};
      PackedBlocksAvx512TwoFour(queries, packed + b * kBlockValues, norms + b * kPackedBlockRows, shifted);
    }
  }
  if (m == 4 && b < blocks) {
    int32_t* const shifted[4] = {out[0] + b * kPackedBlockRows, out[1] + b * kPackedBlockRows,
                                 out[2] + b * kPackedBlockRows, out[3] + b * kPackedBlockRows};
    PackedBlockAvx512OneFour(queries, packed + b * kBlockValues, norms + b * kPackedBlockRows, shifted);
    ++b;
  }
  for (; b < blocks; ++b)
    for (size_t i = 0; i < m; ++i)
      PackedBlockAvx512One(queries[i], packed + b * kBlockValues, norms + b * kPackedBlockRows,
                           out[i] + b * kPackedBlockRows);
}

__attribute__((target("avx2,fma"))) void PqDistanceTableAvx2(const float* query,
                                                             const float* transposed,
                                                             const float* norms, int num_subspaces,
                                                             int sub_dim, float* table) {
  for (int m = 0; m < num_subspaces; ++m) {
    const float* x = query + m * sub_dim;
    float norm = 0;
    for (int i = 0; i < sub_dim; ++i) norm += x[i] * x[i];
    const __m256 offset = _mm256_set1_ps(norm);
    const float* columns = transposed + static_cast<size_t>(m) * sub_dim * 256;
    for (int k = 0; k < 256; k += 8) {
      __m256 acc = _mm256_loadu_ps(norms + m * 256 + k);
      for (int i = 0; i < sub_dim; ++i)
        acc = _mm256_fmadd_ps(_mm256_set1_ps(-2.f * x[i]), _mm256_loadu_ps(columns + i * 256 + k), acc);
      _mm256_storeu_ps(table + m * 256 + k, _mm256_add_ps(acc, offset));
    }
  }
}

// AVX-512: a sub-space's 256 entries in 16 accumulators, one broadcast per dimension.
__attribute__((target("avx512f"))) void PqDistanceTableAvx512(const float* query,
                                                             const float* transposed,
                                                             const float* norms, int num_subspaces,
                                                             int sub_dim, float* table) {
  if (sub_dim != 8) {
    PqDistanceTableAvx2(query, transposed, norms, num_subspaces, sub_dim, table);
    return;
  }
  for (int m = 0; m < num_subspaces; ++m) {
    const float* x = query + m * 8;
    const float* columns = transposed + static_cast<size_t>(m) * 8 * 256;
    __m512 acc[16];
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j) acc[j] = _mm512_loadu_ps(norms + m * 256 + 16 * j);
#pragma GCC unroll 8
    for (int i = 0; i < 8; ++i) {
      const __m512 factor = _mm512_set1_ps(-2.f * x[i]);
#pragma GCC unroll 16
      for (int j = 0; j < 16; ++j)
        acc[j] = _mm512_fmadd_ps(factor, _mm512_loadu_ps(columns + i * 256 + 16 * j), acc[j]);
    }
    float norm = 0;
    for (int i = 0; i < 8; ++i) norm += x[i] * x[i];
    const __m512 offset = _mm512_set1_ps(norm);
#pragma GCC unroll 16
    for (int j = 0; j < 16; ++j) _mm512_storeu_ps(table + m * 256 + 16 * j, _mm512_add_ps(acc[j], offset));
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

// The RIGLOC_SIMD cap ("" when unset); an unknown value is reported once and ignored.
std::string SimdLimit() {
  const char* cap = std::getenv("RIGLOC_SIMD");
  const std::string limit = cap == nullptr ? "" : cap;
  if (limit.empty() || limit == "avx2" || limit == "sse2" || limit == "portable") return limit;
  static const bool reported = [&] {
    std::fprintf(stderr, "rigloc: RIGLOC_SIMD='%s' is not one of avx2, sse2, portable; ignored\n",
                 limit.c_str());
    return true;
  }();
  (void)reported;
  return "";
}

struct FloatKernel {
  void (*run)(const float*, const float*, size_t, float*);
  void (*pq_table)(const float*, const float*, const float*, int, int, float*);
  const char* name;
};

FloatKernel SelectFloatKernel() {
  const std::string limit = SimdLimit();
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && limit != "portable" &&
      limit != "sse2") {
    if (__builtin_cpu_supports("avx512f") && limit != "avx2")
      return {DotProductsAvx2, PqDistanceTableAvx512, "avx512"};
    return {DotProductsAvx2, PqDistanceTableAvx2, "avx2"};
  }
#endif
  return {DotProductsPortable, PqDistanceTablePortable, "portable"};
}

// A one-block kernel applied to each block in turn.
template <void (*Block)(const int16_t* const*, size_t, const int16_t*, const int32_t*, int32_t* const*)>
void EachBlock(const int16_t* const* queries, size_t m, const int16_t* packed, const int32_t* norms,
               size_t blocks, int32_t* const* out) {
  for (size_t b = 0; b < blocks; ++b) {
    int32_t* shifted[4];
    for (size_t i = 0; i < m; ++i) shifted[i] = out[i] + b * kPackedBlockRows;
    Block(queries, m, packed + b * kBlockValues, norms + b * kPackedBlockRows, shifted);
  }
}

struct PackedKernel {
  void (*blocks)(const int16_t* const*, size_t, const int16_t*, const int32_t*, size_t, int32_t* const*);
  size_t (*argmin)(const int32_t*, size_t);
  void (*smallest_k)(const int32_t*, size_t, size_t, int*);
  void (*quantize)(const float*, size_t, float, int16_t*);
  const char* name;
};

// RIGLOC_SIMD=avx2, =sse2 or =portable caps the choice (the tests run every kernel this way).
PackedKernel SelectPackedKernel() {
  const std::string limit = SimdLimit();
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && limit != "portable" && limit != "sse2") {
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vnni") && limit != "avx2")
      return {PackedBlocksAvx512, ArgMinAvx2, SmallestKAvx512, QuantizeAvx2, "avx512-vnni"};
    return {EachBlock<PackedBlockAvx2>, ArgMinAvx2, SmallestKAvx2, QuantizeAvx2, "avx2"};
  }
#endif
#if defined(__x86_64__)
  if (limit != "portable") return {EachBlock<PackedBlockSse2>, ArgMinPortable, SmallestKPortable, QuantizePortable, "sse2"};
#endif
  return {EachBlock<PackedBlockPortable>, ArgMinPortable, SmallestKPortable, QuantizePortable, "portable"};
}

const FloatKernel kFloatKernel = SelectFloatKernel();
const PackedKernel kPackedKernel = SelectPackedKernel();

}  // namespace

void DotProducts128(const float* query, const float* rows, size_t n, float* out) {
  kFloatKernel.run(query, rows, n, out);
}

void PqDistanceTable(const float* query, const float* transposed, const float* norms,
                     int num_subspaces, int sub_dim, float* table) {
  kFloatKernel.pq_table(query, transposed, norms, num_subspaces, sub_dim, table);
}

size_t PackedBlocks(size_t rows) { return (rows + kPackedBlockRows - 1) / kPackedBlockRows; }

std::vector<int16_t> PackRowsI16(const int16_t* rows, size_t n) {
  std::vector<int16_t> packed(PackedBlocks(n) * kBlockValues, 0);
  for (size_t r = 0; r < n; ++r) {
    int16_t* block = packed.data() + (r / kPackedBlockRows) * kBlockValues;
    const size_t lane = r % kPackedBlockRows;
    for (size_t p = 0; p < kPairs; ++p) {
      block[2 * kPackedBlockRows * p + 2 * lane] = rows[128 * r + 2 * p];
      block[2 * kPackedBlockRows * p + 2 * lane + 1] = rows[128 * r + 2 * p + 1];
    }
  }
  return packed;
}

void PackedDistancesI16(const int16_t* const* queries, size_t m, const int16_t* packed,
                        const int32_t* norms, size_t blocks, int32_t* out, size_t out_stride) {
  // Four queries at a time against every block: a cell's blocks (a few KB) stay in L1.
  for (size_t q = 0; q < m; q += 4) {
    const size_t group = m - q < 4 ? m - q : 4;
    int32_t* rows_out[4];
    for (size_t i = 0; i < group; ++i) rows_out[i] = out + (q + i) * out_stride;
    kPackedKernel.blocks(queries + q, group, packed, norms, blocks, rows_out);
  }
}

size_t ArgMinI32(const int32_t* values, size_t n) { return kPackedKernel.argmin(values, n); }

void SmallestKI32(const int32_t* values, size_t n, size_t k, int* indices) {
  kPackedKernel.smallest_k(values, n, k, indices);
}

void QuantizeI16(const float* values, size_t n, float scale, int16_t* out) {
  kPackedKernel.quantize(values, n, scale, out);
}

const char* FloatKernelName() { return kFloatKernel.name; }
const char* PackedKernelName() { return kPackedKernel.name; }

}  // namespace rigloc

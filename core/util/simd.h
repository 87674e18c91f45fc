// Dot products of 128-D vectors, the inner loops of word assignment. Vector kernels are selected
// at run time from what the CPU has (function-level target attributes in a translation unit
// without Eigen, so the rest of the build keeps the baseline x86-64 flags that Debian's OpenGV
// and Ceres need); otherwise portable loops give the same results.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace rigloc {

// out[i] = dot(query, rows + 128 * i) for i < n. `rows` is row-major, 128 floats per row.
void DotProducts128(const float* query, const float* rows, size_t n, float* out);

// Product-quantization distance table with 256 centroids per sub-space:
// table[m * 256 + k] = norms[m * 256 + k] - 2 c_{m,k} . x_m + ||x_m||^2, where x_m is the m-th
// `sub_dim` block of `query` and `transposed` holds, per sub-space, sub_dim rows of 256 centroid
// components (dimension-major), so one vector op advances 8 centroids.
void PqDistanceTable(const float* query, const float* transposed, const float* norms,
                     int num_subspaces, int sub_dim, float* table);

// Integer rows packed for DotProductsPackedI16: blocks of kPackedBlockRows rows (the last block
// padded with zero rows); within a block, for each of the 64 dimension pairs (2p, 2p + 1), the
// block's rows' pairs side by side. One multiply-add of a broadcast query pair with one such
// vector advances 16 dot products at once, with no horizontal sums.
constexpr size_t kPackedBlockRows = 16;
size_t PackedBlocks(size_t rows);
std::vector<int16_t> PackRowsI16(const int16_t* rows, size_t n);

// out[q * out_stride + j] = norms[j] - 2 dot(queries[q], row j) for q < m and
// j < kPackedBlockRows * blocks: the squared distance minus the query's squared norm, exact in
// int32 (each query 128 int16 and rows packed by PackRowsI16 with |values| <= 2^11; `norms` has
// an entry per packed row, padding rows included, e.g. INT32_MAX so that they never win).
void PackedDistancesI16(const int16_t* const* queries, size_t m, const int16_t* packed,
                        const int32_t* norms, size_t blocks, int32_t* out, size_t out_stride);

// The first index of the smallest of n values (n >= 1).
size_t ArgMinI32(const int32_t* values, size_t n);

// The indices of the k smallest of n values (1 <= k <= n), ordered by (value, index).
void SmallestKI32(const int32_t* values, size_t n, size_t k, int* indices);

// out[i] = round-to-nearest-even(scale * clamp(values[i], 0, 255)) for i < n, NaN -> 0: uint8
// descriptors (SIFT's range) in fixed point. The same result with every kernel.
void QuantizeI16(const float* values, size_t n, float scale, int16_t* out);

// The kernels in use (packed: "avx512-vnni", "avx2", "sse2", "portable"; float: "avx512",
// "avx2", "portable"), for benchmarks and logs.
const char* FloatKernelName();
const char* PackedKernelName();

}  // namespace rigloc

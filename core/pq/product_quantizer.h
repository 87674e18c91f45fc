// Product quantization (Jegou, Douze, Schmid, PAMI 2011). A D-dimensional vector x is split into
// M sub-vectors x = [x_1 .. x_M] of D/M dimensions; sub-vector m is replaced by the index of its
// nearest centroid c_{m,k}, k < 256, so a code is M bytes.
// Asymmetric distance (query x uncompressed, database code q):
//   d(x, q)^2 = sum_m || x_m - c_{m, q_m} ||^2 = sum_m T[m][q_m],
// with the table T[m][k] = || x_m - c_{m,k} ||^2 computed once per query (M * 256 entries).
// rigloc encodes residuals (descriptor - word centroid), as IVFADC does.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/cluster/kmeans.h"

namespace rigloc {

class ProductQuantizer {
 public:
  static constexpr int kNumCentroids = 256;

  ProductQuantizer() = default;
  // codebooks: M * 256 * (dim / M) floats, sub-space major.
  ProductQuantizer(int dim, int num_subspaces, std::vector<float> codebooks);

  // Trains M sub-space codebooks by k-means on the rows of `vectors`.
  static ProductQuantizer Train(const RowMatrixXf& vectors, int num_subspaces, uint64_t seed,
                                int num_threads);

  int dim() const { return dim_; }
  int num_subspaces() const { return num_subspaces_; }
  int code_size() const { return num_subspaces_; }
  int sub_dim() const { return dim_ / num_subspaces_; }
  const std::vector<float>& codebooks() const { return codebooks_; }

  void Encode(const float* vector, uint8_t* code) const;
  void Decode(const uint8_t* code, float* vector) const;
  // table must hold num_subspaces() * 256 floats.
  void ComputeDistanceTable(const float* vector, float* table) const;
  // The same distance without a table: sum_m ||x_m - c_{m, q_m}||^2, D multiply-adds instead of
  // the table's 256 * D; cheaper when a query meets fewer than a few dozen codes.
  float DirectDistance(const float* vector, const uint8_t* code) const {
    float distance = 0;
    const int d = sub_dim();
    for (int m = 0; m < num_subspaces_; ++m) {
      const float* centroid = Centroid(m, code[m]);
      const float* x = vector + m * d;
      for (int k = 0; k < d; ++k) distance += (x[k] - centroid[k]) * (x[k] - centroid[k]);
    }
    return distance;
  }
  float AsymmetricDistance(const float* table, const uint8_t* code) const {
    float distance = 0;
    for (int m = 0; m < num_subspaces_; ++m) distance += table[m * kNumCentroids + code[m]];
    return distance;
  }

 private:
  const float* Centroid(int m, int k) const {
    return codebooks_.data() + (static_cast<size_t>(m) * kNumCentroids + k) * sub_dim();
  }
  int dim_ = 0;
  int num_subspaces_ = 0;
  std::vector<float> codebooks_;
  std::vector<float> centroid_norms_;  // ||c_{m,k}||^2, for the distance tables
  std::vector<float> transposed_;      // per sub-space: sub_dim rows of 256 components
};

}  // namespace rigloc

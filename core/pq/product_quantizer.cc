#include "core/pq/product_quantizer.h"

#include <limits>

#include "core/util/error.h"
#include "core/util/simd.h"

namespace rigloc {

ProductQuantizer::ProductQuantizer(int dim, int num_subspaces, std::vector<float> codebooks)
    : dim_(dim), num_subspaces_(num_subspaces), codebooks_(std::move(codebooks)) {
  RIGLOC_CHECK_INPUT(num_subspaces > 0 && dim % num_subspaces == 0, "product quantizer: dim ",
                     dim, " is not divisible into ", num_subspaces, " sub-spaces");
  RIGLOC_CHECK_INPUT(codebooks_.size() == static_cast<size_t>(dim) * kNumCentroids,
                     "product quantizer: codebooks hold ", codebooks_.size(), " floats, expected ",
                     static_cast<size_t>(dim) * kNumCentroids);
  centroid_norms_.resize(static_cast<size_t>(num_subspaces) * kNumCentroids);
  transposed_.resize(codebooks_.size());
  const int d = sub_dim();
  for (int m = 0; m < num_subspaces; ++m)
    for (int k = 0; k < kNumCentroids; ++k) {
      const float* c = Centroid(m, k);
      float norm = 0;
      for (int i = 0; i < d; ++i) {
        norm += c[i] * c[i];
        transposed_[(static_cast<size_t>(m) * d + i) * kNumCentroids + k] = c[i];
      }
      centroid_norms_[m * kNumCentroids + k] = norm;
    }
}

ProductQuantizer ProductQuantizer::Train(const RowMatrixXf& vectors, int num_subspaces,
                                         uint64_t seed, int num_threads) {
  const int dim = static_cast<int>(vectors.cols());
  RIGLOC_CHECK_INPUT(num_subspaces > 0 && dim % num_subspaces == 0, "product quantizer: dim ",
                     dim, " is not divisible into ", num_subspaces, " sub-spaces");
  RIGLOC_CHECK_INPUT(vectors.rows() >= kNumCentroids, "product quantizer: ", vectors.rows(),
                     " training vectors are too few (need at least ", kNumCentroids, ")");
  const int sub_dim = dim / num_subspaces;
  std::vector<float> codebooks(static_cast<size_t>(dim) * kNumCentroids);
  for (int m = 0; m < num_subspaces; ++m) {
    const RowMatrixXf sub = vectors.middleCols(m * sub_dim, sub_dim);
    KMeansOptions options;
    options.num_clusters = kNumCentroids;
    options.max_iterations = 20;
    options.seed = seed + m;
    options.num_threads = num_threads;
    const RowMatrixXf centroids = TrainKMeans(sub, options);
    std::copy(centroids.data(), centroids.data() + centroids.size(),
              codebooks.begin() + static_cast<size_t>(m) * kNumCentroids * sub_dim);
  }
  return ProductQuantizer(dim, num_subspaces, std::move(codebooks));
}

void ProductQuantizer::Encode(const float* vector, uint8_t* code) const {
  // Over the transposed codebooks: the 256 distances of a sub-space accumulate side by side (the
  // compiler vectorizes the inner loop), each summed over the sub-space's dimensions in order as
  // a per-centroid loop would sum it.
  const int d = sub_dim();
  alignas(64) float distances[kNumCentroids];
  for (int m = 0; m < num_subspaces_; ++m) {
    const float* x = vector + m * d;
    const float* t = transposed_.data() + static_cast<size_t>(m) * d * kNumCentroids;
    for (int k = 0; k < kNumCentroids; ++k) {
      const float diff = x[0] - t[k];
      distances[k] = diff * diff;
    }
    for (int i = 1; i < d; ++i) {
      const float xi = x[i];
      const float* row = t + static_cast<size_t>(i) * kNumCentroids;
      for (int k = 0; k < kNumCentroids; ++k) {
        const float diff = xi - row[k];
        distances[k] += diff * diff;
      }
    }
    int best_k = 0;
    for (int k = 1; k < kNumCentroids; ++k)
      if (distances[k] < distances[best_k]) best_k = k;
    code[m] = static_cast<uint8_t>(best_k);
  }
}

void ProductQuantizer::Decode(const uint8_t* code, float* vector) const {
  const int d = sub_dim();
  for (int m = 0; m < num_subspaces_; ++m) {
    const float* c = Centroid(m, code[m]);
    for (int i = 0; i < d; ++i) vector[m * d + i] = c[i];
  }
}

void ProductQuantizer::ComputeDistanceTable(const float* vector, float* table) const {
  // T[m][k] = ||x_m||^2 - 2 c_{m,k} . x_m + ||c_{m,k}||^2 (core/util/simd.h).
  PqDistanceTable(vector, transposed_.data(), centroid_norms_.data(), num_subspaces_, sub_dim(), table);
}

}  // namespace rigloc

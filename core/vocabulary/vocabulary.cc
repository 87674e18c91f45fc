#include "core/vocabulary/vocabulary.h"

#include <flann/flann.hpp>
#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>

#include "core/util/error.h"
#include "core/util/simd.h"

namespace rigloc {

bool VocabularyOptions::IsValid(std::string* error) const {
  if (num_words < 2) {
    *error = "num_words = " + std::to_string(num_words) + ". Violated constraint: >= 2";
    return false;
  }
  if (flann_checks < 1) {
    *error = "flann_checks = " + std::to_string(flann_checks) + ". Violated constraint: >= 1";
    return false;
  }
  if (coarse_candidates < 1) {
    *error = "coarse_candidates = " + std::to_string(coarse_candidates) + ". Violated constraint: >= 1";
    return false;
  }
  if (flann_branching < 2) {
    *error = "flann_branching = " + std::to_string(flann_branching) + ". Violated constraint: >= 2";
    return false;
  }
  return true;
}

struct Vocabulary::Index {
  std::unique_ptr<flann::Index<flann::L2<float>>> flann;
  // Two-level assignment: coarse cell centres and, per cell, its words' centroids and norms.
  RowMatrixXf coarse;
  Eigen::VectorXf coarse_norms;
  std::vector<RowMatrixXf> cell_centroids;
  std::vector<Eigen::VectorXf> cell_norms;
  std::vector<std::vector<int>> cell_words;
  // kTwoLevelInt16: the same centres rounded to integers (row-major, 128 per row), exact norms.
  std::vector<int16_t> coarse_i16;
  std::vector<int32_t> coarse_norms_i32;
  std::vector<std::vector<int16_t>> cell_centroids_i16;
  std::vector<std::vector<int32_t>> cell_norms_i32;
};

namespace {

// Fixed point with 3 fractional bits: descriptors and centroids in [0, 255] become integers up to
// 2040, so 128-D dot products stay below 2^29 and ||c||^2 - 2 x.c fits int32. Rounding the
// centroids to 1/8 perturbs squared distances by well under 1 % (whole units: ~5 %, which cost
// 5 points of overcast localization on the demo world).
constexpr float kFixedScale = 8;

void RoundRows(const RowMatrixXf& rows, std::vector<int16_t>* out, std::vector<int32_t>* norms) {
  out->resize(rows.size());
  norms->assign(rows.rows(), 0);
  for (Eigen::Index r = 0; r < rows.rows(); ++r)
    for (Eigen::Index k = 0; k < rows.cols(); ++k) {
      const int16_t value = static_cast<int16_t>(std::lround(kFixedScale * rows(r, k)));
      (*out)[r * rows.cols() + k] = value;
      (*norms)[r] += static_cast<int32_t>(value) * value;
    }
}

}  // namespace

Vocabulary::Vocabulary() = default;
Vocabulary::Vocabulary(Vocabulary&&) noexcept = default;
Vocabulary& Vocabulary::operator=(Vocabulary&&) noexcept = default;
Vocabulary::~Vocabulary() = default;

Vocabulary::Vocabulary(RowMatrixXf centroids, int flann_checks, int flann_branching,
                       WordAssignment assignment, int coarse_candidates)
    : centroids_(std::move(centroids)),
      flann_checks_(flann_checks),
      flann_branching_(flann_branching),
      assignment_(assignment),
      coarse_candidates_(coarse_candidates),
      index_(std::make_unique<Index>()) {
  RIGLOC_ASSERT(centroids_.rows() >= 2);
  if (assignment_ == WordAssignment::kTwoLevel || assignment_ == WordAssignment::kTwoLevelInt16) {
    const int num_cells = std::max(
        2, std::min<int>(static_cast<int>(std::lround(2 * std::sqrt(centroids_.rows()))),
                         static_cast<int>(centroids_.rows()) / 2));
    KMeansOptions kmeans;
    kmeans.num_clusters = num_cells;
    kmeans.max_iterations = 20;
    kmeans.seed = 4242;
    kmeans.num_threads = 1;
    index_->coarse = TrainKMeans(centroids_, kmeans);
    index_->coarse_norms = index_->coarse.rowwise().squaredNorm();
    std::vector<int> cell_of_word(centroids_.rows());
    AssignNearestExact(centroids_, index_->coarse, 1, cell_of_word.data());
    index_->cell_words.assign(num_cells, {});
    for (Eigen::Index w = 0; w < centroids_.rows(); ++w)
      index_->cell_words[cell_of_word[w]].push_back(static_cast<int>(w));
    index_->cell_centroids.resize(num_cells);
    index_->cell_norms.resize(num_cells);
    for (int c = 0; c < num_cells; ++c) {
      const auto& words = index_->cell_words[c];
      index_->cell_centroids[c].resize(words.size(), centroids_.cols());
      for (size_t i = 0; i < words.size(); ++i)
        index_->cell_centroids[c].row(i) = centroids_.row(words[i]);
      index_->cell_norms[c] = index_->cell_centroids[c].rowwise().squaredNorm();
    }
    if (assignment_ == WordAssignment::kTwoLevelInt16) {
      RIGLOC_ASSERT(centroids_.cols() == 128);
      RIGLOC_CHECK_INPUT(centroids_.minCoeff() >= 0 && centroids_.maxCoeff() <= 255,
                         "vocabulary: two-level16 assignment needs centroid components within "
                         "[0, 255] (SIFT's range); they span [", centroids_.minCoeff(), ", ",
                         centroids_.maxCoeff(), "]");
      RoundRows(index_->coarse, &index_->coarse_i16, &index_->coarse_norms_i32);
      index_->cell_centroids_i16.resize(num_cells);
      index_->cell_norms_i32.resize(num_cells);
      for (int c = 0; c < num_cells; ++c)
        RoundRows(index_->cell_centroids[c], &index_->cell_centroids_i16[c], &index_->cell_norms_i32[c]);
    }
    return;
  }
  // FLANN picks k-means centres with rand(): seed it so the tree is reproducible. Index
  // construction happens once per map load, before any concurrent use.
  static std::mutex seed_mutex;
  std::lock_guard<std::mutex> lock(seed_mutex);
  flann::seed_random(12345);
  flann::Matrix<float> dataset(centroids_.data(), centroids_.rows(), centroids_.cols());
  index_->flann = std::make_unique<flann::Index<flann::L2<float>>>(
      dataset, flann::KMeansIndexParams(flann_branching_, 11, flann::FLANN_CENTERS_KMEANSPP));
  index_->flann->buildIndex();
}

Vocabulary Vocabulary::Train(const RowMatrixXf& descriptors, const VocabularyOptions& options) {
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "vocabulary: ", error);
  KMeansOptions kmeans;
  kmeans.num_clusters = options.num_words;
  kmeans.max_iterations = options.kmeans_iterations;
  kmeans.seed = options.seed;
  kmeans.num_threads = options.num_threads;
  kmeans.approximate_assignment = true;
  return Vocabulary(TrainKMeans(descriptors, kmeans), options.flann_checks,
                    options.flann_branching, options.assignment, options.coarse_candidates);
}

void Vocabulary::AssignTwoLevel(const float* descriptors, size_t n, int* words) const {
  const int num_cells = static_cast<int>(index_->coarse.rows());
  const int candidates = std::min(coarse_candidates_, num_cells);
  std::vector<float> dots(std::max<size_t>(num_cells, centroids_.rows()));
  std::vector<std::pair<float, int>> cells(num_cells);
  for (size_t i = 0; i < n; ++i) {
    const float* query = descriptors + 128 * i;
    // ||x - c||^2 - ||x||^2 = ||c||^2 - 2 x.c
    DotProducts128(query, index_->coarse.data(), num_cells, dots.data());
    for (int c = 0; c < num_cells; ++c) cells[c] = {index_->coarse_norms[c] - 2.0f * dots[c], c};
    std::partial_sort(cells.begin(), cells.begin() + candidates, cells.end());
    float best = std::numeric_limits<float>::max();
    int best_word = 0;
    for (int k = 0; k < candidates; ++k) {
      const int cell = cells[k].second;
      const size_t size = index_->cell_words[cell].size();
      DotProducts128(query, index_->cell_centroids[cell].data(), size, dots.data());
      const float* norms = index_->cell_norms[cell].data();
      for (size_t j = 0; j < size; ++j) {
        const float value = norms[j] - 2.0f * dots[j];
        if (value < best) {
          best = value;
          best_word = index_->cell_words[cell][j];
        }
      }
    }
    words[i] = best_word;
  }
}

void Vocabulary::AssignTwoLevelInt16(const float* descriptors, size_t n, int* words) const {
  const int num_cells = static_cast<int>(index_->coarse_norms_i32.size());
  const int candidates = std::min(coarse_candidates_, num_cells);
  std::vector<int32_t> dots(std::max<size_t>(num_cells, centroids_.rows()));
  std::vector<std::pair<int32_t, int>> cells(num_cells);
  alignas(32) int16_t query[128];
  for (size_t i = 0; i < n; ++i) {
    for (int k = 0; k < 128; ++k)
      query[k] = static_cast<int16_t>(
          std::lrint(kFixedScale * std::clamp(descriptors[128 * i + k], 0.f, 255.f)));
    // ||x - c||^2 - ||x||^2 = ||c||^2 - 2 x.c in fixed point, exact in int32.
    DotProducts128I16(query, index_->coarse_i16.data(), num_cells, dots.data());
    for (int c = 0; c < num_cells; ++c) cells[c] = {index_->coarse_norms_i32[c] - 2 * dots[c], c};
    std::partial_sort(cells.begin(), cells.begin() + candidates, cells.end());
    int32_t best = std::numeric_limits<int32_t>::max();
    int best_word = 0;
    for (int k = 0; k < candidates; ++k) {
      const int cell = cells[k].second;
      const size_t size = index_->cell_words[cell].size();
      DotProducts128I16(query, index_->cell_centroids_i16[cell].data(), size, dots.data());
      const int32_t* norms = index_->cell_norms_i32[cell].data();
      for (size_t j = 0; j < size; ++j) {
        const int32_t value = norms[j] - 2 * dots[j];
        if (value < best) {
          best = value;
          best_word = index_->cell_words[cell][j];
        }
      }
    }
    words[i] = best_word;
  }
}

void Vocabulary::Assign(const float* descriptors, size_t n, int* words) const {
  RIGLOC_ASSERT(index_ != nullptr);
  if (n == 0) return;
  if (assignment_ == WordAssignment::kTwoLevelInt16) {
    AssignTwoLevelInt16(descriptors, n, words);
    return;
  }
  if (assignment_ == WordAssignment::kTwoLevel) {
    AssignTwoLevel(descriptors, n, words);
    return;
  }
  std::vector<float> distances(n);
  flann::Matrix<float> query(const_cast<float*>(descriptors), n, centroids_.cols());
  flann::Matrix<int> indices(words, n, 1);
  flann::Matrix<float> distance_matrix(distances.data(), n, 1);
  flann::SearchParams params(flann_checks_);
  params.cores = 1;
  index_->flann->knnSearch(query, indices, distance_matrix, 1, params);
}

int Vocabulary::Assign(const float* descriptor) const {
  int word = -1;
  Assign(descriptor, 1, &word);
  return word;
}

}  // namespace rigloc

#include "core/vocabulary/vocabulary.h"

#include <flann/flann.hpp>
#include <algorithm>
#include <cmath>
#include <limits>
#include <mutex>

#include "core/util/error.h"
#include "core/util/simd.h"
#include "core/types/features.h"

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
  // kTwoLevelInt16: the same centres rounded to fixed point and packed for the block kernel
  // (core/util/simd.h), with their exact integer norms.
  std::vector<int16_t> coarse_packed;
  std::vector<int32_t> coarse_norms_i32;
  std::vector<std::vector<int16_t>> cell_packed;
  std::vector<std::vector<int32_t>> cell_norms_i32;
  size_t max_cell_words = 0;
};

namespace {

// Fixed point with 3 fractional bits: descriptors and centroids in [0, 255] become integers up to
// 2040, so 128-D dot products stay below 2^29 and ||c||^2 - 2 x.c fits int32. Rounding the
// centroids to 1/8 perturbs squared distances by well under 1 % (whole units: ~5 %, which cost
// 5 points of overcast localization on the demo world).
constexpr float kFixedScale = 8;

// Rounds the rows to fixed point and packs them for PackedDistancesI16; the norms are padded to
// the packed rows with INT32_MAX, which no real row's distance reaches.
void RoundAndPackRows(const RowMatrixXf& rows, std::vector<int16_t>* packed,
                      std::vector<int32_t>* norms) {
  std::vector<int16_t> rounded(rows.size());
  norms->assign(PackedBlocks(rows.rows()) * kPackedBlockRows, std::numeric_limits<int32_t>::max());
  for (Eigen::Index r = 0; r < rows.rows(); ++r) {
    (*norms)[r] = 0;
    for (Eigen::Index k = 0; k < rows.cols(); ++k) {
      const int16_t value = static_cast<int16_t>(std::lround(kFixedScale * rows(r, k)));
      rounded[r * rows.cols() + k] = value;
      (*norms)[r] += static_cast<int32_t>(value) * value;
    }
  }
  *packed = PackRowsI16(rounded.data(), rows.rows());
}

}  // namespace

Vocabulary::Vocabulary() : centroids_(std::make_shared<RowMatrixXf>()) {}
Vocabulary::Vocabulary(const Vocabulary&) = default;
Vocabulary& Vocabulary::operator=(const Vocabulary&) = default;
Vocabulary::~Vocabulary() = default;

Vocabulary::Vocabulary(RowMatrixXf centroids, int flann_checks, int flann_branching,
                       WordAssignment assignment, int coarse_candidates)
    : centroids_(std::make_shared<RowMatrixXf>(std::move(centroids))),
      flann_checks_(flann_checks),
      flann_branching_(flann_branching),
      assignment_(assignment),
      coarse_candidates_(coarse_candidates) {
  // Built here, then shared read-only by every copy (the tiles of a city share one vocabulary).
  const auto index = std::make_shared<Index>();
  const RowMatrixXf& centroids_ref = *centroids_;
  RIGLOC_ASSERT(centroids_ref.rows() >= 2);
  if (assignment_ == WordAssignment::kTwoLevel || assignment_ == WordAssignment::kTwoLevelInt16) {
    const int num_cells = std::max(
        2, std::min<int>(static_cast<int>(std::lround(2 * std::sqrt(centroids_ref.rows()))),
                         static_cast<int>(centroids_ref.rows()) / 2));
    KMeansOptions kmeans;
    kmeans.num_clusters = num_cells;
    kmeans.max_iterations = 20;
    kmeans.seed = 4242;
    kmeans.num_threads = 1;
    const RowMatrixXf centres = TrainKMeans(centroids_ref, kmeans);
    std::vector<int> cell_of_word(centroids_ref.rows());
    AssignNearestExact(centroids_ref, centres, 1, cell_of_word.data());
    // Cells without words stay (a query whose nearest cells include one searches fewer words):
    // maps built before store words chosen this way, and the server must choose the same.
    index->cell_words.assign(centres.rows(), {});
    for (Eigen::Index w = 0; w < centroids_ref.rows(); ++w)
      index->cell_words[cell_of_word[w]].push_back(static_cast<int>(w));
    index->coarse = centres;
    index->coarse_norms = index->coarse.rowwise().squaredNorm();
    for (const auto& words : index->cell_words)
      index->max_cell_words = std::max(index->max_cell_words, words.size());
    index->cell_centroids.resize(num_cells);
    index->cell_norms.resize(num_cells);
    for (int c = 0; c < num_cells; ++c) {
      const auto& words = index->cell_words[c];
      index->cell_centroids[c].resize(words.size(), centroids_ref.cols());
      for (size_t i = 0; i < words.size(); ++i)
        index->cell_centroids[c].row(i) = centroids_ref.row(words[i]);
      index->cell_norms[c] = index->cell_centroids[c].rowwise().squaredNorm();
    }
    if (assignment_ == WordAssignment::kTwoLevelInt16) {
      RIGLOC_ASSERT(centroids_ref.cols() == kDescriptorDim);
      RIGLOC_CHECK_INPUT(centroids_ref.minCoeff() >= 0 && centroids_ref.maxCoeff() <= 255,
                         "vocabulary: two-level16 assignment needs centroid components within "
                         "[0, 255] (SIFT's range); they span [", centroids_ref.minCoeff(), ", ",
                         centroids_ref.maxCoeff(), "]");
      RoundAndPackRows(index->coarse, &index->coarse_packed, &index->coarse_norms_i32);
      index->cell_packed.resize(num_cells);
      index->cell_norms_i32.resize(num_cells);
      for (int c = 0; c < num_cells; ++c)
        RoundAndPackRows(index->cell_centroids[c], &index->cell_packed[c], &index->cell_norms_i32[c]);
    }
    index_ = index;
    return;
  }
  // FLANN picks k-means centres with rand(): seed it so the tree is reproducible. Index
  // construction happens once per map load, before any concurrent use.
  static std::mutex seed_mutex;
  std::lock_guard<std::mutex> lock(seed_mutex);
  flann::seed_random(12345);
  flann::Matrix<float> dataset(centroids_->data(), centroids_ref.rows(), centroids_ref.cols());
  index->flann = std::make_unique<flann::Index<flann::L2<float>>>(
      dataset, flann::KMeansIndexParams(flann_branching_, 11, flann::FLANN_CENTERS_KMEANSPP));
  index->flann->buildIndex();
  index_ = index;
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
  std::vector<float> dots(std::max<size_t>(num_cells, centroids_->rows()));
  std::vector<std::pair<float, int>> cells(num_cells);
  for (size_t i = 0; i < n; ++i) {
    const float* query = descriptors + kDescriptorDim * i;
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

// Batched: all queries meet the coarse centres first; then the (query, cell) pairs are grouped
// by cell, so that each cell's packed centroids are read once per batch and stay in L1 for all
// the queries that search it (per-query search streamed ~50 KB of centroids from L3 per query).
// The result is the per-descriptor search's: among equal distances the nearer-ranked cell, then
// the smaller word wins, so a descriptor's word does not depend on the batch it comes in.
void Vocabulary::AssignTwoLevelInt16(const float* descriptors, size_t n, int* words) const {
  const Index& index = *index_;
  const size_t num_cells = index.cell_words.size();
  const size_t candidates = std::min<size_t>(coarse_candidates_, num_cells);
  const size_t coarse_blocks = PackedBlocks(num_cells);
  constexpr size_t kBatch = 4096;   // queries per pass: 1 MB in fixed point
  constexpr size_t kGroup = 64;     // queries per kernel call
  const size_t stride = kPackedBlockRows * std::max(coarse_blocks, PackedBlocks(index.max_cell_words));
  // Per-thread scratch, reused across calls (this runs for every camera of every frame).
  thread_local struct {
    std::vector<int16_t> queries;
    std::vector<int32_t> distances, best;
    std::vector<const int16_t*> pointers;
    std::vector<int> cell_of_pair, pair_order, cell_begin, cell_fill, best_rank;
  } scratch;
  auto& [queries, distances, best, pointers, cell_of_pair, pair_order, cell_begin, cell_fill,
         best_rank] = scratch;
  queries.resize(kDescriptorDim * std::min(n, kBatch));
  distances.resize(kGroup * stride);
  pointers.resize(kGroup);
  cell_begin.resize(num_cells + 1);
  cell_fill.resize(num_cells);
  for (size_t batch = 0; batch < n; batch += kBatch) {
    const size_t m = std::min(kBatch, n - batch);
    QuantizeI16(descriptors + kDescriptorDim * batch, kDescriptorDim * m, kFixedScale, queries.data());
    // Coarse: ||x - c||^2 - ||x||^2 = ||c||^2 - 2 x.c, exact in int32; keep the nearest cells.
    cell_of_pair.resize(m * candidates);
    for (size_t group = 0; group < m; group += kGroup) {
      const size_t g = std::min(kGroup, m - group);
      for (size_t q = 0; q < g; ++q) pointers[q] = queries.data() + kDescriptorDim * (group + q);
      PackedDistancesI16(pointers.data(), g, index.coarse_packed.data(),
                         index.coarse_norms_i32.data(), coarse_blocks, distances.data(), stride);
      for (size_t q = 0; q < g; ++q)
        SmallestKI32(distances.data() + q * stride, num_cells, candidates,
                     cell_of_pair.data() + (group + q) * candidates);
    }
    // Group the pairs by cell (counting sort), then search each cell for all its queries.
    std::fill(cell_begin.begin(), cell_begin.end(), 0);
    for (int cell : cell_of_pair) ++cell_begin[cell + 1];
    for (size_t c = 0; c < num_cells; ++c) cell_begin[c + 1] += cell_begin[c];
    std::copy(cell_begin.begin(), cell_begin.end() - 1, cell_fill.begin());
    pair_order.resize(cell_of_pair.size());
    for (size_t pair = 0; pair < cell_of_pair.size(); ++pair)
      pair_order[cell_fill[cell_of_pair[pair]]++] = static_cast<int>(pair);
    best.assign(m, std::numeric_limits<int32_t>::max());
    best_rank.assign(m, static_cast<int>(candidates));
    int* batch_words = words + batch;
    std::fill(batch_words, batch_words + m, 0);
    for (size_t cell = 0; cell < num_cells; ++cell) {
      const std::vector<int>& cell_words = index.cell_words[cell];
      if (cell_words.empty()) continue;
      const size_t blocks = PackedBlocks(cell_words.size());
      for (int begin = cell_begin[cell]; begin < cell_begin[cell + 1]; begin += kGroup) {
        const size_t g = std::min<size_t>(kGroup, cell_begin[cell + 1] - begin);
        for (size_t q = 0; q < g; ++q)
          pointers[q] = queries.data() + kDescriptorDim * (pair_order[begin + q] / candidates);
        PackedDistancesI16(pointers.data(), g, index.cell_packed[cell].data(),
                           index.cell_norms_i32[cell].data(), blocks, distances.data(), stride);
        for (size_t q = 0; q < g; ++q) {
          // The cell's nearest word: the first of equals, as a cell's words are ascending.
          const int32_t* row = distances.data() + q * stride;
          const size_t j = ArgMinI32(row, blocks * kPackedBlockRows);
          const int query = pair_order[begin + q] / static_cast<int>(candidates);
          const int rank = pair_order[begin + q] % static_cast<int>(candidates);
          if (row[j] < best[query] || (row[j] == best[query] && rank < best_rank[query])) {
            best[query] = row[j];
            best_rank[query] = rank;
            batch_words[query] = cell_words[j];
          }
        }
      }
    }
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
  flann::Matrix<float> query(const_cast<float*>(descriptors), n, centroids_->cols());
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

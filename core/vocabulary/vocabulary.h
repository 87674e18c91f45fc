// Visual vocabulary: k-means centroids of 128-D SIFT descriptors (Sivic & Zisserman 2003).
// Two ways to assign a descriptor to a word, both deterministic, so the map builder and the
// server assign the same descriptor to the same word:
//  - kFlann: FLANN's hierarchical k-means tree (Muja & Lowe 2009), `flann_checks` leaves;
//  - kTwoLevel: the words are grouped by k-means into G ~ 2 sqrt(K) coarse cells; a descriptor is
//    compared exactly (AVX2 dot products when available) with the G cell centres, then with the
//    words of its `coarse_candidates` nearest cells (as Active Search uses a coarse vocabulary
//    level). About (G + candidates * K / G) distance computations instead of FLANN's tree walk.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "core/cluster/kmeans.h"

namespace rigloc {

// kTwoLevel: exact float distances within the coarse cells searched. kTwoLevelInt16: the same
// in 16-bit fixed point (1/8 units; descriptor components must lie in [0, 255], as SIFT's
// uint8 do) with integer arithmetic: half the bytes per centroid, the same words up to the
// rounding of the centroids to 1/8.
enum class WordAssignment : int32_t { kFlann = 0, kTwoLevel = 1, kTwoLevelInt16 = 2 };

struct VocabularyOptions {
  int num_words = 4096;
  WordAssignment assignment = WordAssignment::kTwoLevelInt16;
  int coarse_candidates = 4;
  int kmeans_iterations = 12;
  uint64_t seed = 1;
  int num_threads = 1;
  // FLANN search effort for word assignment (leaves checked in the k-means tree).
  int flann_checks = 32;
  int flann_branching = 16;

  bool IsValid(std::string* error) const;
};

class Vocabulary {
 public:
  // Trains on `descriptors` (n x 128, uint8 as float).
  static Vocabulary Train(const RowMatrixXf& descriptors, const VocabularyOptions& options);

  Vocabulary();
  Vocabulary(RowMatrixXf centroids, int flann_checks, int flann_branching,
             WordAssignment assignment = WordAssignment::kFlann, int coarse_candidates = 3);
  // Copies share the centroids and the assignment index (both read-only once built); a move is
  // a copy, so that no vocabulary is ever left without centroids.
  Vocabulary(const Vocabulary&);
  Vocabulary& operator=(const Vocabulary&);
  ~Vocabulary();

  size_t num_words() const { return static_cast<size_t>(centroids_->rows()); }
  const RowMatrixXf& centroids() const { return *centroids_; }
  // True when `other` is a copy of this one (shares its centroids).
  bool SharesWith(const Vocabulary& other) const { return centroids_ == other.centroids_; }
  int flann_checks() const { return flann_checks_; }
  int flann_branching() const { return flann_branching_; }
  WordAssignment assignment() const { return assignment_; }
  int coarse_candidates() const { return coarse_candidates_; }

  // Word of each of n descriptors (n x 128 floats, row-major). Thread-safe.
  void Assign(const float* descriptors, size_t n, int* words) const;
  int Assign(const float* descriptor) const;

 private:
  struct Index;
  void AssignTwoLevel(const float* descriptors, size_t n, int* words) const;
  void AssignTwoLevelInt16(const float* descriptors, size_t n, int* words) const;
  std::shared_ptr<RowMatrixXf> centroids_;  // never null; not changed once constructed
  int flann_checks_ = 32;
  int flann_branching_ = 16;
  WordAssignment assignment_ = WordAssignment::kFlann;
  int coarse_candidates_ = 3;
  std::shared_ptr<const Index> index_;
};

}  // namespace rigloc

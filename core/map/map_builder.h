// Builds a Map from a COLMAP reconstruction and its feature database (Geppert et al. 2019,
// "Map creation"; the per-(word, point) mean descriptors follow Active Search, Sattler et al.
// PAMI 2017): a vocabulary trained by k-means on the track descriptors, every track descriptor
// assigned to a word with FLANN, one mean descriptor per (word, point), stored as PQ codes of its
// residual to the word centroid; each point keeps the images that saw it.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "core/map/map.h"

namespace rigloc {

struct MapBuilderOptions {
  int num_words = 2048;
  int kmeans_iterations = 12;
  size_t max_training_descriptors = 100000;
  // Track descriptors used per point (evenly spread over the track); all images still count for
  // co-visibility.
  int max_descriptors_per_point = 12;
  int pq_subspaces = 16;
  size_t max_pq_training = 50000;
  WordAssignment assignment = WordAssignment::kTwoLevelInt16;
  int coarse_candidates = 4;
  int flann_checks = 32;
  int flann_branching = 16;
  uint64_t seed = 1;
  int num_threads = 2;
  // Geodetic origin of the model's frame (ENU there), stored in the map for WGS84 priors.
  std::optional<Geodetic> geodetic_origin;

  bool IsValid(std::string* error) const;
};

// Throws InputError naming the file for missing files, model images missing in the database,
// descriptors that are not 128-D, or too little data to train.
Map BuildMap(const std::string& model_folder, const std::string& database_path,
             const MapBuilderOptions& options);

}  // namespace rigloc

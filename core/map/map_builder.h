// Builds a Map from a COLMAP reconstruction and its feature database (Geppert et al. 2019,
// "Map creation"; the per-(word, point) mean descriptors follow Active Search, Sattler et al.
// PAMI 2017): a vocabulary trained by k-means on the track descriptors, every track descriptor
// assigned to a word with FLANN, one mean descriptor per (word, point), stored as PQ codes of its
// residual to the word centroid; each point keeps the images that saw it.
#pragma once

#include <cstdint>
#include <optional>
#include <string>

#include "core/io/colmap_model.h"
#include "core/map/map.h"
#include "core/map/tiles.h"

namespace rigloc {

// The vocabulary sized to the map: one word per kPointsPerWord map points, rounded to the
// nearest power of two (so 5.7-11.3 points per word), within [16, 2^20] and no more than the
// track descriptors. Measured (docs/BENCHMARKS.md, "Vocabulary size"): on the Strecha maps
// (1,188-4,133 points) a word per 2 points already lost a fountain-P11 image and a 1,032-point
// car-rig map lost a camera at 0.5; 8 keeps a 4x margin, and fewer words only cost time (2-3x
// at 32 words). It gives the 4,969-point test world 512 words and the 17,190-point demo
// map 2048, the sizes they were tuned with.
constexpr size_t kPointsPerWord = 8;
int WordsForMap(size_t num_points, size_t num_descriptors);

struct MapBuilderOptions {
  // 0: sized to the map (WordsForMap); else the vocabulary size.
  int num_words = 0;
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
  // Co-visible neighbours per point stored in the map (Map::stored_neighbors; the localizer's
  // default num_neighbors), so that a server loading it does not search them; 0: not stored.
  int stored_neighbors = 200;
  // BuildTiledMap: one vocabulary and quantizer for all tiles (false: each tile trains its own).
  bool shared_tile_codebooks = true;

  bool IsValid(std::string* error) const;
};

// Throws InputError naming the file for missing files, model images missing in the database,
// descriptors that are not 128-D, or too little data to train.
Map BuildMap(const std::string& model_folder, const std::string& database_path,
             const MapBuilderOptions& options);
// A vocabulary and a product quantizer for the residuals to its words, trained once for many
// maps (the tiles of a city).
struct SharedCodebooks {
  Vocabulary vocabulary;
  ProductQuantizer pq;
};

// The same from a model in memory (`model_folder` names it in errors and the map's metadata);
// with `shared`, the map takes its vocabulary (a copy sharing its data) and quantizer instead of
// training its own.
Map BuildMapFromModel(const ColmapModel& model, const std::string& model_folder,
                      const std::string& database_path, const MapBuilderOptions& options,
                      const SharedCodebooks* shared = nullptr);

// A tiled map (docs/FORMATS.md, "Tile directory"): the model cut into tiles (CutIntoTiles), one
// vocabulary and one product quantizer trained for all of them (on descriptors drawn from images
// all over the model; the vocabulary sized to the largest tile unless options.num_words is
// given), each tile built as its own map with them into out_dir/tile_<id>.rlm, tile by tile so
// that only one tile's features are held at a time, then out_dir/tiles.txt. Returns the index
// written. Throws InputError as BuildMap does, and for a size or margin out of range.
TileIndex BuildTiledMap(const std::string& model_folder, const std::string& database_path,
                        const MapBuilderOptions& options, double tile_size, double margin,
                        const std::string& out_dir);

}  // namespace rigloc

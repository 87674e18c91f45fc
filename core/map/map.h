// The localization map held in memory by the server (Geppert et al. 2019, "Map creation"):
//  - 3D points (point_in_world, metres) with their COLMAP ids;
//  - the mapping images and, per point, the images that saw it (co-visibility);
//  - a visual vocabulary and, per word, an inverted list of (point, PQ code of the mean of the
//    point's descriptors that fell into that word), the code being the residual to the word
//    centroid;
//  - free-form metadata (source, build options, later a geodetic origin).
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry/geodetic.h"
#include "core/geometry/rigid3.h"
#include "core/pq/product_quantizer.h"
#include "core/vocabulary/vocabulary.h"

namespace rigloc {

struct MapImage {
  uint32_t colmap_image_id = 0;
  std::string name;
  Rigid3d cam_from_world;
};

struct Map {
  std::vector<Eigen::Vector3d> points_in_world;
  std::vector<uint64_t> point_ids;  // COLMAP point3D ids, parallel to points_in_world
  std::vector<MapImage> images;
  // Co-visibility as CSR: images of point p are point_images[point_image_offsets[p] ..
  // point_image_offsets[p+1]) (indices into `images`).
  std::vector<uint32_t> point_image_offsets;
  std::vector<uint32_t> point_images;
  Vocabulary vocabulary;
  ProductQuantizer pq;
  // Inverted file as CSR: entries of word w are [word_offsets[w], word_offsets[w+1]).
  std::vector<uint32_t> word_offsets;
  std::vector<uint32_t> entry_points;  // point index per entry
  std::vector<uint8_t> entry_codes;    // pq.code_size() bytes per entry
  std::map<std::string, std::string> metadata;
  // Optional (file section NBRS; issue 18, fast start): BuildMapIndex's co-visible neighbour
  // lists for stored_num_neighbors, each list in ascending point order (the index restores the
  // nearest-first order from the points), so that a load need not search them again. Empty
  // (0, no offsets) when not stored.
  int stored_num_neighbors = 0;
  std::vector<uint32_t> stored_neighbor_offsets;  // CSR over points
  std::vector<uint32_t> stored_neighbors;
  // Parallel to stored_neighbors (stored_num_neighbors <= 256 only): each neighbour's place in
  // its list's nearest-first order, so that a load needs no sort. Empty: sorted at load.
  std::vector<uint8_t> stored_neighbor_ranks;

  size_t num_points() const { return points_in_world.size(); }
  size_t num_words() const { return vocabulary.num_words(); }
  size_t num_entries() const { return entry_points.size(); }
  size_t WordSize(size_t word) const { return word_offsets[word + 1] - word_offsets[word]; }
  const uint8_t* EntryCode(size_t entry) const {
    return entry_codes.data() + entry * static_cast<size_t>(pq.code_size());
  }

  // Throws InputError (naming `what`) if the parts disagree: sizes, indices, finiteness.
  void CheckConsistency(const std::string& what) const;
};

struct MapStats {
  size_t num_points = 0;
  size_t num_images = 0;
  size_t num_words = 0;
  size_t num_entries = 0;
  size_t empty_words = 0;
  // List-size distribution over non-empty words.
  double list_size_mean = 0;
  size_t list_size_median = 0;
  size_t list_size_p90 = 0;
  size_t list_size_p99 = 0;
  size_t list_size_max = 0;
  double covisibility_mean = 0;  // images per point
  std::map<std::string, size_t> bytes;  // bytes per part in memory
};

// The map frame's geodetic origin (metadata "geo.origin" = "LAT_DEG LON_DEG ALT_M"; the map
// frame is then ENU at that origin), if the map has one. Throws InputError if it is malformed.
std::optional<Geodetic> MapGeodeticOrigin(const Map& map);
std::string FormatGeodeticOrigin(const Geodetic& origin);

MapStats ComputeMapStats(const Map& map);
std::string FormatMapStats(const MapStats& stats, const Map& map);

}  // namespace rigloc

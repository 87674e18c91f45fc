#include "core/map/map.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>

#include "core/util/error.h"
#include "core/types/features.h"

namespace rigloc {

void Map::CheckConsistency(const std::string& what) const {
  const size_t n = points_in_world.size();
  RIGLOC_CHECK_INPUT(point_ids.size() == n, what, ": ", point_ids.size(), " point ids for ", n,
                     " points");
  for (size_t p = 0; p < n; ++p) {
    RIGLOC_CHECK_INPUT(points_in_world[p].allFinite(), what, ": point ", p, " is not finite");
    // The map frame is local (ENU around the geodetic origin, or the model's own frame): a point
    // beyond 10,000 km of its origin is a corrupted value (found by fuzz_map_file; the grid of
    // the co-visibility index could not have held it).
    RIGLOC_CHECK_INPUT(points_in_world[p].cwiseAbs().maxCoeff() <= 1e7, what, ": point ", p,
                       " at (", points_in_world[p].transpose(), ") is beyond 10,000 km of the map origin");
  }
  RIGLOC_CHECK_INPUT(point_image_offsets.size() == n + 1, what,
                     ": co-visibility offsets do not match the number of points");
  RIGLOC_CHECK_INPUT(point_image_offsets.front() == 0 &&
                         point_image_offsets.back() == point_images.size() &&
                         std::is_sorted(point_image_offsets.begin(), point_image_offsets.end()),
                     what, ": co-visibility offsets are not monotonic");
  for (uint32_t image : point_images)
    RIGLOC_CHECK_INPUT(image < images.size(), what, ": co-visibility names image ", image,
                       " of ", images.size());
  // Covisible() intersects two points' lists by merging: each must be strictly ascending.
  for (size_t p = 0; p < n; ++p)
    for (uint32_t k = point_image_offsets[p] + 1; k < point_image_offsets[p + 1]; ++k)
      RIGLOC_CHECK_INPUT(point_images[k - 1] < point_images[k], what, ": co-visibility images of point ",
                         p, " are not strictly ascending");
  RIGLOC_CHECK_INPUT(vocabulary.num_words() >= 2, what, ": vocabulary has fewer than 2 words");
  RIGLOC_CHECK_INPUT(vocabulary.centroids().cols() == kDescriptorDim, what, ": vocabulary is ",
                     vocabulary.centroids().cols(), "-D, expected 128");
  RIGLOC_CHECK_INPUT(vocabulary.centroids().allFinite(), what, ": vocabulary is not finite");
  RIGLOC_CHECK_INPUT(pq.dim() == kDescriptorDim, what, ": product quantizer is ", pq.dim(),
                     "-D, expected 128");
  RIGLOC_CHECK_INPUT(word_offsets.size() == vocabulary.num_words() + 1, what,
                     ": inverted file has ", word_offsets.size(), " offsets for ",
                     vocabulary.num_words(), " words");
  RIGLOC_CHECK_INPUT(word_offsets.front() == 0 && word_offsets.back() == entry_points.size() &&
                         std::is_sorted(word_offsets.begin(), word_offsets.end()),
                     what, ": inverted file offsets are not monotonic");
  RIGLOC_CHECK_INPUT(entry_codes.size() == entry_points.size() * pq.code_size(), what,
                     ": inverted file has ", entry_codes.size(), " code bytes for ",
                     entry_points.size(), " entries");
  for (uint32_t point : entry_points)
    RIGLOC_CHECK_INPUT(point < n, what, ": inverted file names point ", point, " of ", n);
  if (stored_num_neighbors > 0 || !stored_neighbor_offsets.empty() || !stored_neighbors.empty()) {
    RIGLOC_CHECK_INPUT(stored_num_neighbors > 0 && stored_neighbor_offsets.size() == n + 1, what,
                       ": stored neighbours: ", stored_neighbor_offsets.size(), " offsets for ", n,
                       " points, ", stored_num_neighbors, " per point");
    RIGLOC_CHECK_INPUT(stored_neighbor_offsets.front() == 0 &&
                           stored_neighbor_offsets.back() == stored_neighbors.size() &&
                           std::is_sorted(stored_neighbor_offsets.begin(), stored_neighbor_offsets.end()),
                       what, ": stored neighbour offsets are not monotonic");
    RIGLOC_CHECK_INPUT(stored_neighbor_ranks.empty() ||
                           (stored_neighbor_ranks.size() == stored_neighbors.size() && stored_num_neighbors <= 256),
                       what, ": ", stored_neighbor_ranks.size(), " stored neighbour ranks for ",
                       stored_neighbors.size(), " neighbours (ranks need at most 256 per point)");
    for (size_t p = 0; p < n; ++p) {
      const uint32_t begin = stored_neighbor_offsets[p], end = stored_neighbor_offsets[p + 1];
      RIGLOC_CHECK_INPUT(end - begin <= static_cast<uint32_t>(stored_num_neighbors), what,
                         ": point ", p, " has ", end - begin, " stored neighbours, more than ",
                         stored_num_neighbors);
      for (uint32_t k = begin; k < end; ++k) {
        RIGLOC_CHECK_INPUT(stored_neighbors[k] < n && stored_neighbors[k] != p &&
                               (k == begin || stored_neighbors[k - 1] < stored_neighbors[k]),
                           what, ": stored neighbours of point ", p,
                           " are not ascending distinct other points of the map");
      }
      if (!stored_neighbor_ranks.empty()) {
        // A permutation of 0 .. count - 1.
        uint64_t seen[4] = {0, 0, 0, 0};
        for (uint32_t k = begin; k < end; ++k) {
          const uint8_t rank = stored_neighbor_ranks[k];
          RIGLOC_CHECK_INPUT(rank < end - begin && !(seen[rank / 64] >> (rank % 64) & 1), what,
                             ": stored neighbour ranks of point ", p, " are not a permutation");
          seen[rank / 64] |= uint64_t{1} << (rank % 64);
        }
      }
    }
  }
  try {
    MapGeodeticOrigin(*this);
  } catch (const InputError& error) {
    ThrowInputError(what, ": ", error.what());
  }
}

std::optional<Geodetic> MapGeodeticOrigin(const Map& map) {
  const auto it = map.metadata.find("geo.origin");
  if (it == map.metadata.end()) return std::nullopt;
  std::istringstream stream(it->second);
  double latitude, longitude, altitude;
  RIGLOC_CHECK_INPUT(static_cast<bool>(stream >> latitude >> longitude >> altitude) &&
                         std::abs(latitude) <= 90 && std::abs(longitude) <= 180 &&
                         std::isfinite(altitude),
                     "map metadata geo.origin = '", it->second,
                     "' is not 'LAT_DEG LON_DEG ALT_M' within range");
  return Geodetic{latitude * M_PI / 180, longitude * M_PI / 180, altitude};
}

std::string FormatGeodeticOrigin(const Geodetic& origin) {
  char buffer[96];
  std::snprintf(buffer, sizeof(buffer), "%.9f %.9f %.3f", origin.latitude * 180 / M_PI,
                origin.longitude * 180 / M_PI, origin.altitude);
  return buffer;
}

MapStats ComputeMapStats(const Map& map) {
  MapStats stats;
  stats.num_points = map.num_points();
  stats.num_images = map.images.size();
  stats.num_words = map.num_words();
  stats.num_entries = map.num_entries();
  std::vector<size_t> sizes;
  for (size_t w = 0; w < map.num_words(); ++w) {
    const size_t size = map.WordSize(w);
    if (size == 0)
      ++stats.empty_words;
    else
      sizes.push_back(size);
  }
  std::sort(sizes.begin(), sizes.end());
  if (!sizes.empty()) {
    stats.list_size_mean = static_cast<double>(stats.num_entries) / sizes.size();
    stats.list_size_median = sizes[sizes.size() / 2];
    stats.list_size_p90 = sizes[std::min(sizes.size() - 1, sizes.size() * 90 / 100)];
    stats.list_size_p99 = sizes[std::min(sizes.size() - 1, sizes.size() * 99 / 100)];
    stats.list_size_max = sizes.back();
  }
  stats.covisibility_mean =
      map.num_points() ? static_cast<double>(map.point_images.size()) / map.num_points() : 0;
  stats.bytes["points"] = map.points_in_world.size() * sizeof(Eigen::Vector3d) +
                          map.point_ids.size() * sizeof(uint64_t);
  stats.bytes["covisibility"] = (map.point_image_offsets.size() + map.point_images.size()) * 4;
  if (map.stored_num_neighbors > 0)
    stats.bytes["stored_neighbors"] = (map.stored_neighbor_offsets.size() + map.stored_neighbors.size()) * 4 +
                                      map.stored_neighbor_ranks.size();
  size_t image_bytes = 0;
  for (const auto& image : map.images) image_bytes += sizeof(MapImage) + image.name.size();
  stats.bytes["images"] = image_bytes;
  stats.bytes["vocabulary"] = map.vocabulary.centroids().size() * sizeof(float);
  stats.bytes["pq_codebooks"] = map.pq.codebooks().size() * sizeof(float);
  stats.bytes["inverted_file"] =
      map.word_offsets.size() * 4 + map.entry_points.size() * 4 + map.entry_codes.size();
  return stats;
}

std::string FormatMapStats(const MapStats& stats, const Map& map) {
  std::ostringstream out;
  out << "points        " << stats.num_points << "\n"
      << "images        " << stats.num_images << "\n"
      << "words         " << stats.num_words << " (" << stats.empty_words << " empty)\n"
      << "entries       " << stats.num_entries << " (word, point) mean descriptors, "
      << map.pq.code_size() << "-byte PQ codes\n"
      << "list sizes    mean " << stats.list_size_mean << ", median " << stats.list_size_median
      << ", p90 " << stats.list_size_p90 << ", p99 " << stats.list_size_p99 << ", max "
      << stats.list_size_max << "\n"
      << "co-visibility " << stats.covisibility_mean << " images per point\n";
  if (const auto origin = MapGeodeticOrigin(map))
    out << "geodetic     origin " << FormatGeodeticOrigin(*origin)
        << " (lat deg, lon deg, alt m; map frame = ENU there)\n";
  else
    out << "geodetic     none (map-frame priors only)\n";
  size_t total = 0;
  for (const auto& [part, bytes] : stats.bytes) {
    out << "bytes         " << part << " " << bytes << "\n";
    total += bytes;
  }
  out << "bytes         total " << total << "\n";
  for (const auto& [key, value] : map.metadata) out << "meta          " << key << " = " << value << "\n";
  return out.str();
}

}  // namespace rigloc

#include "core/localizer/tiled_localizer.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <limits>

#include "core/io/binary_io.h"
#include "core/map/map_file.h"
#include "core/map/map_index.h"
#include "core/util/crc32.h"
#include "core/util/error.h"
#include "core/util/timer.h"

namespace rigloc {

TiledLocalizer::TiledLocalizer(const std::string& dir, const LocalizerOptions& options, int threads,
                               const Region& region)
    : options_(options), region_(region) {
  const std::string index_path = (std::filesystem::path(dir) / kTileIndexName).string();
  index_ = ReadTileIndex(index_path);
  city_ = index_;
  if (region.enabled()) {
    const size_t all = index_.tiles.size();
    index_.tiles.erase(std::remove_if(index_.tiles.begin(), index_.tiles.end(),
                                      [&](const TileEntry& entry) { return !region.Holds(entry.id); }),
                       index_.tiles.end());
    RIGLOC_CHECK_INPUT(!index_.tiles.empty(), index_path, ": region ", region.Name(), " (", region.tiles, " x ",
                       region.tiles, " tiles of ", index_.tile_size, " m) holds none of its ", all, " tiles");
  }
  const std::string frame = index_.geodetic_origin ? FormatGeodeticOrigin(*index_.geodetic_origin) : "none";
  const Timer timer;
  for (const TileEntry& entry : index_.tiles) {
    const std::string path = (std::filesystem::path(dir) / entry.file).string();
    RIGLOC_CHECK_INPUT(std::filesystem::exists(path), path, ": tile ", entry.id.Name(), " listed in ",
                       index_path, " is missing");
    const std::string bytes = ReadFileBytes(path);
    RIGLOC_CHECK_INPUT(bytes.size() == entry.bytes, path, ": tile ", entry.id.Name(), " has ", bytes.size(),
                       " bytes, the index says ", entry.bytes, " (truncated, or not the file the index was written with)");
    RIGLOC_CHECK_INPUT(Crc32(0, bytes.data(), bytes.size()) == entry.crc32, path, ": tile ", entry.id.Name(),
                       " does not have the index's CRC-32 (changed since the index was written)");
    Tile tile;
    tile.map = std::make_unique<Map>(DeserializeMap(bytes, path));
    const auto id = tile.map->metadata.find("tile.id");
    RIGLOC_CHECK_INPUT(id != tile.map->metadata.end() && id->second == entry.id.Name(), path,
                       ": the map is ", id == tile.map->metadata.end() ? "not a tile" : "tile " + id->second,
                       ", the index lists it as tile ", entry.id.Name());
    const std::optional<Geodetic> origin = MapGeodeticOrigin(*tile.map);
    const std::string tile_frame = origin ? FormatGeodeticOrigin(*origin) : "none";
    RIGLOC_CHECK_INPUT(tile_frame == frame, path, ": tile ", entry.id.Name(), " is in another frame (geodetic origin ",
                       tile_frame, ", the index's: ", frame, "): a tile of another city");
    auto map_index = BuildIndexReleasingStoredNeighbors(tile.map.get(), options.num_neighbors, threads);
    tile.localizer = std::make_unique<Localizer>(*tile.map, options, map_index);
    LocalizerOptions scout = options;
    scout.ransac.max_iterations = std::min(scout.ransac.max_iterations, kScoutIterations);
    scout.ransac.min_iterations = std::min(scout.ransac.min_iterations, scout.ransac.max_iterations);
    tile.scout = std::make_unique<Localizer>(*tile.map, scout, map_index);
    tiles_.push_back(std::move(tile));
  }
  spdlog::info("tiled map {}{}: {} tiles of {:.0f} m (margin {:.0f} m), {} points, loaded in {:.0f} ms", dir,
               region.enabled() ? ", region " + region.Name() : "", tiles_.size(), index_.tile_size, index_.margin,
               num_points(), timer.ElapsedMs());
}

size_t TiledLocalizer::num_points() const {
  size_t n = 0;
  for (const Tile& tile : tiles_) n += tile.map->num_points();
  return n;
}

void TiledLocalizer::WarmUp() const {
  for (const Tile& tile : tiles_) tile.localizer->WarmUp();
}

TiledResult TiledLocalizer::Localize(const RigCalibration& rig, const RigFrame& frame, LocalizationMode mode,
                                     const PosePrior* prior, const std::function<bool()>* cancelled,
                                     std::optional<double> ratio_2d3d, int hint) const {
  TiledResult out;
  std::vector<size_t> candidates;
  if (prior) {
    out.by_prior = true;
    // A tile serves rigs in its square grown by the margin (its points reach that far), so a
    // rig in a square too sparse to be a tile of its own is served by its neighbours.
    candidates = index_.TilesNear(prior->position_in_world.head<2>(), prior->position_uncertainty + index_.margin);
    if (candidates.empty()) {
      out.result.status = LocalizationStatus::kNoPose;
      char reason[200];
      std::snprintf(reason, sizeof(reason), "the prior (%.1f, %.1f) +- %.1f m is outside every tile of the map",
                    prior->position_in_world.x(), prior->position_in_world.y(), prior->position_uncertainty);
      out.result.reason = reason;
      return out;
    }
  } else if (hint >= 0 && static_cast<size_t>(hint) < tiles_.size()) {
    const Eigen::Vector2d centre =
        index_.SquareMin(index_.tiles[hint].id) + Eigen::Vector2d::Constant(index_.tile_size / 2);
    candidates = index_.TilesNear(centre, std::numeric_limits<double>::infinity());
  } else {
    for (size_t i = 0; i < tiles_.size(); ++i) candidates.push_back(i);
  }
  double total_ms = 0;
  size_t comparisons = 0;
  // One pass over `order` with the full or the scout localizers; true once a pose lies in the
  // square of the tile that gave it (its points are all a rig there sees: no other tile needed).
  std::vector<size_t> scout_inliers(tiles_.size(), 0);
  auto pass = [&](const std::vector<size_t>& order, bool scouting) {
    for (size_t i : order) {
      out.searched.push_back(index_.tiles[i].id);
      const Localizer& localizer = scouting ? *tiles_[i].scout : *tiles_[i].localizer;
      LocalizationResult result = localizer.Localize(rig, frame, mode, prior, cancelled, ratio_2d3d);
      total_ms += result.stats.time_total_ms;
      comparisons += result.stats.descriptor_comparisons;
      scout_inliers[i] = result.stats.num_inliers;
      const bool better = out.tile < 0 ? true
                                       : result.success() && (!out.result.success() ||
                                                              result.inliers.size() > out.result.inliers.size());
      if (better) {
        out.result = std::move(result);
        out.tile = static_cast<int>(i);
      }
      if (cancelled && (*cancelled)()) return true;
      if (out.result.success() && out.tile == static_cast<int>(i) &&
          index_.TileAt(out.result.world_from_rig().translation.head<2>()) == index_.tiles[i].id)
        return true;
    }
    return false;
  };
  // Several candidates: first each with the scout's RANSAC budget (a wrong tile's outliers cost
  // the whole budget, the right tile's pose is found within it), then, if none gave a pose in
  // its own square, with the full budget, most scout inliers first.
  bool done = false;
  if (candidates.size() > 1) {
    done = pass(candidates, true);
    if (!done && !out.result.success()) {
      std::stable_sort(candidates.begin(), candidates.end(),
                       [&](size_t a, size_t b) { return scout_inliers[a] > scout_inliers[b]; });
      out.tile = -1;
    }
  }
  if (!done && !out.result.success()) pass(candidates, false);
  if (!out.result.success()) out.tile = -1;
  out.result.stats.time_total_ms = total_ms;
  out.result.stats.descriptor_comparisons = comparisons;
  return out;
}

}  // namespace rigloc

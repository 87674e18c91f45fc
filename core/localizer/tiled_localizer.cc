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

const char* TileLoadingName(TileLoading loading) {
  switch (loading) {
    case TileLoading::kAtStart: return "start";
    case TileLoading::kInBackground: return "background";
    case TileLoading::kOnDemand: return "demand";
  }
  return "?";
}

TileLoading ParseTileLoading(const std::string& name, const std::string& what) {
  for (TileLoading loading : {TileLoading::kAtStart, TileLoading::kInBackground, TileLoading::kOnDemand})
    if (name == TileLoadingName(loading)) return loading;
  ThrowInputError(what, ": '", name, "' is not a way to read tiles (start, background or demand)");
}

TiledLocalizer::TiledLocalizer(const std::string& dir, const LocalizerOptions& options, int threads,
                               const Region& region, TileLoading loading)
    : options_(options), region_(region), loading_(loading), threads_(threads), dir_(dir) {
  index_path_ = (std::filesystem::path(dir) / kTileIndexName).string();
  index_ = ReadTileIndex(index_path_);
  city_ = index_;
  if (region.enabled()) {
    const size_t all = index_.tiles.size();
    index_.tiles.erase(std::remove_if(index_.tiles.begin(), index_.tiles.end(),
                                      [&](const TileEntry& entry) { return !region.Holds(entry.id); }),
                       index_.tiles.end());
    RIGLOC_CHECK_INPUT(!index_.tiles.empty(), index_path_, ": region ", region.Name(), " (", region.tiles, " x ",
                       region.tiles, " tiles of ", index_.tile_size, " m) holds none of its ", all, " tiles");
  }
  frame_ = index_.geodetic_origin ? FormatGeodeticOrigin(*index_.geodetic_origin) : "none";
  const Timer timer;
  for (size_t i = 0; i < index_.tiles.size(); ++i) {
    tiles_.push_back(std::make_unique<Tile>());
    CheckAtStart(index_.tiles[i]);
    // A later read needs no second look at the head: the file's CRC-32 against the index's
    // tells that it is the file checked here.
    if (loading == TileLoading::kAtStart) Read(i, tiles_.back().get());  // throws: nothing to unwind
  }
  spdlog::info("tiled map {}{}: {} tiles of {:.0f} m (margin {:.0f} m), {} points, {} in {:.0f} ms", dir,
               region.enabled() ? ", region " + region.Name() : "", tiles_.size(), index_.tile_size, index_.margin,
               num_points(), loading == TileLoading::kAtStart ? "read" : "checked (to be read " +
                   std::string(loading == TileLoading::kInBackground ? "in the background)" : "when first needed)"),
               timer.ElapsedMs());
  if (loading == TileLoading::kInBackground) {
    reader_ = std::thread([this] {
      const Timer all;
      // Load records a failed read (any std::exception) in the tile; nothing may escape this
      // thread, which would end the process.
      for (size_t i = 0; i < tiles_.size() && !stop_.load(); ++i) {
        try {
          Load(i);
        } catch (...) {
          spdlog::error("tiled map {}: reading tile {} failed in an unexpected way", dir_, index_.tiles[i].id.Name());
        }
      }
      if (!stop_.load())
        spdlog::info("tiled map {}: {} of {} tiles read in the background in {:.0f} ms", dir_, num_loaded(),
                     tiles_.size(), all.ElapsedMs());
    });
  }
}

TiledLocalizer::~TiledLocalizer() {
  stop_.store(true);
  if (reader_.joinable()) reader_.join();
}

void TiledLocalizer::CheckAtStart(const TileEntry& entry) const {
  const std::string path = (std::filesystem::path(dir_) / entry.file).string();
  RIGLOC_CHECK_INPUT(std::filesystem::exists(path), path, ": tile ", entry.id.Name(), " listed in ", index_path_,
                     " is missing");
  std::error_code error;
  const uint64_t size = std::filesystem::file_size(path, error);
  RIGLOC_CHECK_INPUT(!error, path, ": tile ", entry.id.Name(), ": cannot read its size (", error.message(), ")");
  RIGLOC_CHECK_INPUT(size == entry.bytes, path, ": tile ", entry.id.Name(), " has ", size, " bytes, the index says ",
                     entry.bytes, " (truncated, or not the file the index was written with)");
  const std::map<std::string, std::string> metadata = ReadMapFileMetadata(path);
  const auto id = metadata.find("tile.id");
  RIGLOC_CHECK_INPUT(id != metadata.end() && id->second == entry.id.Name(), path, ": the map is ",
                     id == metadata.end() ? "not a tile" : "tile " + id->second, ", the index lists it as tile ",
                     entry.id.Name());
  Map head;  // MapGeodeticOrigin reads the metadata only
  head.metadata = metadata;
  const std::optional<Geodetic> origin = MapGeodeticOrigin(head);
  const std::string tile_frame = origin ? FormatGeodeticOrigin(*origin) : "none";
  RIGLOC_CHECK_INPUT(tile_frame == frame_, path, ": tile ", entry.id.Name(), " is in another frame (geodetic origin ",
                     tile_frame, ", the index's: ", frame_, "): a tile of another city");
}

bool TiledLocalizer::Read(size_t i, Tile* tile) const {
  const TileEntry& entry = index_.tiles[i];
  const std::string path = (std::filesystem::path(dir_) / entry.file).string();
  const std::string bytes = ReadFileBytes(path);
  RIGLOC_CHECK_INPUT(bytes.size() == entry.bytes, path, ": tile ", entry.id.Name(), " has ", bytes.size(),
                     " bytes, the index says ", entry.bytes, " (truncated, or not the file the index was written with)");
  RIGLOC_CHECK_INPUT(Crc32(0, bytes.data(), bytes.size()) == entry.crc32, path, ": tile ", entry.id.Name(),
                     " does not have the index's CRC-32 (changed since the index was written)");
  if (stop_.load()) return false;  // being destroyed: no need to finish
  auto map = std::make_unique<Map>(DeserializeMap(bytes, path, &vocabularies_));
  RIGLOC_CHECK_INPUT(map->num_points() == entry.num_points, path, ": tile ", entry.id.Name(), " has ",
                     map->num_points(), " points, the index says ", entry.num_points);
  if (stop_.load()) return false;
  // Every part made first, then moved into the tile: a throw leaves the tile as it was.
  auto map_index = BuildIndexReleasingStoredNeighbors(map.get(), options_.num_neighbors, threads_);
  auto localizer = std::make_unique<Localizer>(*map, options_, map_index);
  LocalizerOptions scout_options = options_;
  scout_options.ransac.max_iterations = std::min(scout_options.ransac.max_iterations, kScoutIterations);
  scout_options.ransac.min_iterations =
      std::min(scout_options.ransac.min_iterations, scout_options.ransac.max_iterations);
  auto scout = std::make_unique<Localizer>(*map, scout_options, map_index);
  MapStats stats = ComputeMapStats(*map);
  tile->stats = std::move(stats);
  tile->localizer = std::move(localizer);
  tile->scout = std::move(scout);
  tile->map = std::move(map);
  tile->ready.store(true, std::memory_order_release);
  return true;
}

bool TiledLocalizer::Load(size_t i) const {
  Tile& tile = *tiles_.at(i);
  if (tile.ready.load(std::memory_order_acquire)) return true;
  const std::lock_guard<std::mutex> lock(tile.mutex);
  if (tile.ready.load(std::memory_order_acquire)) return true;
  if (tile.failed.load(std::memory_order_acquire)) return false;
  const Timer timer;
  try {
    if (!Read(i, &tile)) return false;  // abandoned: the localizer is being destroyed
  } catch (const std::exception& error) {  // InputError for a bad file; bad_alloc, I/O errors
    tile.error = error.what();
    tile.failed.store(true, std::memory_order_release);
    spdlog::error("tiled map {}: tile {} cannot be read, it is not matched against: {}", dir_,
                  index_.tiles[i].id.Name(), tile.error);
    return false;
  }
  if (loading_ != TileLoading::kAtStart)
    spdlog::info("tiled map {}: tile {} read ({} points) in {:.0f} ms", dir_, index_.tiles[i].id.Name(),
                 index_.tiles[i].num_points, timer.ElapsedMs());
  return true;
}

bool TiledLocalizer::LoadAll() const {
  bool ok = true;
  for (size_t i = 0; i < tiles_.size(); ++i) ok = Load(i) && ok;
  return ok;
}

const Map* TiledLocalizer::loaded_map(size_t i) const {
  const Tile& tile = *tiles_.at(i);
  return tile.ready.load(std::memory_order_acquire) ? tile.map.get() : nullptr;
}

const Localizer* TiledLocalizer::loaded_localizer(size_t i) const {
  const Tile& tile = *tiles_.at(i);
  return tile.ready.load(std::memory_order_acquire) ? tile.localizer.get() : nullptr;
}

const MapStats* TiledLocalizer::loaded_stats(size_t i) const {
  const Tile& tile = *tiles_.at(i);
  return tile.ready.load(std::memory_order_acquire) ? &tile.stats : nullptr;
}

std::vector<size_t> TiledLocalizer::loaded_tiles() const {
  std::vector<size_t> out;
  for (size_t i = 0; i < tiles_.size(); ++i)
    if (tiles_[i]->ready.load(std::memory_order_acquire)) out.push_back(i);
  return out;
}

std::map<std::string, uint64_t> TiledLocalizer::HeldBytes(const std::vector<size_t>& tiles) const {
  std::map<std::string, uint64_t> bytes;
  std::vector<const Map*> read;
  for (size_t i : tiles) {
    const MapStats* stats = loaded_stats(i);
    if (!stats) continue;
    const Map* map = loaded_map(i);
    const bool shared = std::any_of(read.begin(), read.end(),
                                    [&](const Map* other) { return other->vocabulary.SharesWith(map->vocabulary); });
    for (const auto& [part, n] : stats->bytes)
      if (!(shared && part == "vocabulary")) bytes[part] += n;
    bytes["index"] += loaded_localizer(i)->index()->MemoryBytes();
    read.push_back(map);
  }
  return bytes;
}

size_t TiledLocalizer::num_loaded() const {
  size_t n = 0;
  for (const auto& tile : tiles_) n += tile->ready.load(std::memory_order_acquire) ? 1 : 0;
  return n;
}

std::vector<std::string> TiledLocalizer::tile_errors() const {
  std::vector<std::string> out;
  for (size_t i = 0; i < tiles_.size(); ++i)  // no lock: a read in progress must not hold this back
    if (tiles_[i]->failed.load(std::memory_order_acquire))
      out.push_back("tile " + index_.tiles[i].id.Name() + ": " + tiles_[i]->error);
  return out;
}

size_t TiledLocalizer::num_points() const {
  size_t n = 0;
  for (const TileEntry& entry : index_.tiles) n += entry.num_points;
  return n;
}

void TiledLocalizer::WarmUp() const {
  for (size_t i = 0; i < tiles_.size(); ++i)
    if (const Localizer* localizer = loaded_localizer(i)) localizer->WarmUp();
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
      if (cancelled && (*cancelled)()) return true;  // before a read it could not interrupt
      if (!loaded_localizer(i)) {  // the frame waits for its tile to be read
        const Timer read;
        const bool ok = Load(i);
        out.read_ms += read.ElapsedMs();
        total_ms += read.ElapsedMs();
        if (!ok) continue;  // a tile that cannot be read (logged, in tile_errors)
      }
      out.searched.push_back(index_.tiles[i].id);
      const Localizer& localizer = scouting ? *tiles_[i]->scout : *tiles_[i]->localizer;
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

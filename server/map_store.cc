#include "server/map_store.h"

#include <sys/stat.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>

#include "core/io/binary_io.h"
#include "core/map/map_file.h"
#include "core/map/map_index.h"
#include "server/credentials.h"  // Sha256Hex
#include "core/util/error.h"
#include "core/util/timer.h"
#include "proto/service_convert.h"

namespace rigloc {

FileStamp StampOfFile(const std::string& path) {
  struct stat status {};
  RIGLOC_CHECK_INPUT(::stat(path.c_str(), &status) == 0, path, ": cannot open (",
                     std::strerror(errno), ")");
  FileStamp stamp;
  stamp.size = static_cast<uint64_t>(status.st_size);
  stamp.mtime_ns = static_cast<int64_t>(status.st_mtim.tv_sec) * 1000000000 + status.st_mtim.tv_nsec;
  return stamp;
}

FileStamp StampOfMap(const std::string& path) {
  return StampOfFile(std::filesystem::is_directory(path)
                         ? (std::filesystem::path(path) / kTileIndexName).string()
                         : path);
}

std::shared_ptr<const ServedMap> ServedMap::Load(const std::string& given_path,
                                                 const LocalizerOptions& options,
                                                 uint64_t generation, const Region& region,
                                                 TileLoading loading) {
  std::string path = given_path;
  RIGLOC_CHECK_INPUT(!region.enabled() || std::filesystem::is_directory(path), path,
                     ": a region (--region) is a part of a tile directory; this is a map file");
  if (std::filesystem::is_directory(path)) {
    while (path.size() > 1 && path.back() == '/') path.pop_back();  // "tiles/" is "tiles"
    const std::string index_path = (std::filesystem::path(path) / kTileIndexName).string();
    RIGLOC_CHECK_INPUT(std::filesystem::exists(index_path), path, ": a directory without ", kTileIndexName,
                       " is not a tiled map (docs/FORMATS.md, \"Tile directory\")");
    const FileStamp stamp = StampOfFile(index_path);
    const std::string id = Sha256Hex(ReadFileBytes(index_path)).substr(0, 16);
    return std::make_shared<const ServedMap>(std::make_unique<TiledLocalizer>(path, options, 2, region, loading), path, id,
                                             stamp, generation);
  }
  // The stamp before the read: a file replaced during the read is seen as changed next time.
  const FileStamp stamp = StampOfFile(path);
  // Read once (a pipe works too), hashed and parsed from the same bytes.
  std::string bytes = ReadFileBytes(path);
  const std::string id = Sha256Hex(bytes).substr(0, 16);
  Map map = DeserializeMap(bytes, path);
  std::string().swap(bytes);
  // The index first, from the neighbour lists the file stores (if it stores them for this
  // count); then the map drops them: the index holds the same lists (issue 18, fast start).
  auto index = BuildIndexReleasingStoredNeighbors(&map, options.num_neighbors, 2);
  return std::make_shared<const ServedMap>(std::make_shared<const Map>(std::move(map)), options, path,
                                           id, stamp, generation, std::move(index));
}

ServedMap::ServedMap(std::shared_ptr<const Map> map, const LocalizerOptions& options,
                     std::string path, std::string id, FileStamp stamp, uint64_t generation,
                     std::shared_ptr<const MapIndex> index)
    : map_(std::move(map)),
      localizer_(std::make_unique<Localizer>(*map_, options, std::move(index))),
      geodetic_origin_(MapGeodeticOrigin(*map_)),
      frame_(geodetic_origin_ ? FormatGeodeticOrigin(*geodetic_origin_) : "none"),
      id_(std::move(id)),
      path_(std::move(path)),
      stamp_(stamp),
      generation_(generation) {
  const MapStats stats = ComputeMapStats(*map_);
  info_.set_num_points(stats.num_points);
  info_.set_num_images(stats.num_images);
  info_.set_num_words(stats.num_words);
  info_.set_num_entries(stats.num_entries);
  info_.set_empty_words(stats.empty_words);
  info_.set_list_size_mean(stats.list_size_mean);
  info_.set_list_size_median(stats.list_size_median);
  info_.set_list_size_p99(stats.list_size_p99);
  info_.set_list_size_max(stats.list_size_max);
  info_.set_covisibility_mean(stats.covisibility_mean);
  for (const auto& [part, bytes] : stats.bytes) (*info_.mutable_bytes())[part] = bytes;
  // Paths of the machine that built the map (source.*) are reduced to their file names.
  for (const auto& [key, value] : map_->metadata)
    (*info_.mutable_metadata())[key] =
        key.rfind("source.", 0) == 0 ? std::filesystem::path(value).filename().string() : value;
  info_.set_num_tiles(1);
  DescribeAndWarmUp();
}

ServedMap::ServedMap(std::unique_ptr<TiledLocalizer> tiles, std::string path, std::string id, FileStamp stamp,
                     uint64_t generation)
    : tiles_(std::move(tiles)),
      geodetic_origin_(tiles_->index().geodetic_origin),
      frame_(geodetic_origin_ ? FormatGeodeticOrigin(*geodetic_origin_) : "none"),
      id_(std::move(id)),
      path_(std::move(path)),
      stamp_(stamp),
      generation_(generation) {
  info_.set_num_points(tiles_->num_points());  // points in margins counted per tile
  if (geodetic_origin_) (*info_.mutable_metadata())["geo.origin"] = frame_;
  info_.set_num_tiles(static_cast<uint32_t>(tiles_->num_tiles()));
  info_.set_tile_loading(TileLoadingName(tiles_->loading()));
  info_.set_tile_size_m(tiles_->index().tile_size);
  info_.set_tile_margin_m(tiles_->index().margin);
  if (tiles_->region().enabled()) {
    info_.set_region(tiles_->region().Name());
    info_.set_region_tiles(static_cast<uint32_t>(tiles_->region().tiles));
  }
  DescribeAndWarmUp();
}

bool ServedMap::neighbors_from_file() const {
  if (!tiled()) return localizer_->index()->neighbors_from_map;
  for (size_t i = 0; i < tiles_->num_tiles(); ++i)
    if (const Localizer* tile = tiles_->loaded_localizer(i); tile && !tile->index()->neighbors_from_map) return false;
  return true;
}

v1::MapInfo ServedMap::info() const {
  if (!tiled()) return info_;
  v1::MapInfo info = info_;
  uint64_t images = 0, words = 0, entries = 0, empty = 0, loaded = 0;
  const std::vector<size_t> read = tiles_->loaded_tiles();  // one snapshot for every count
  for (size_t i : read) {
    const MapStats* stats = tiles_->loaded_stats(i);
    ++loaded;
    images += stats->num_images;
    words += stats->num_words;
    entries += stats->num_entries;
    empty += stats->empty_words;
    info.set_list_size_max(std::max<uint64_t>(info.list_size_max(), stats->list_size_max));
    info.set_list_size_median(std::max<uint64_t>(info.list_size_median(), stats->list_size_median));
    info.set_list_size_p99(std::max<uint64_t>(info.list_size_p99(), stats->list_size_p99));
  }
  for (const auto& [part, bytes] : tiles_->HeldBytes(read)) (*info.mutable_bytes())[part] = bytes;
  info.set_num_images(images);
  info.set_num_words(words);
  info.set_num_entries(entries);
  info.set_empty_words(empty);
  info.set_list_size_mean(words > empty ? static_cast<double>(entries) / (words - empty) : 0);
  info.set_tiles_loaded(static_cast<uint32_t>(loaded));
  for (const std::string& error : tiles_->tile_errors()) info.add_tile_errors(error);
  return info;
}

ServedResult ServedMap::Localize(const RigCalibration& rig, const RigFrame& frame, LocalizationMode mode,
                                 const PosePrior* prior, const std::function<bool()>* cancelled,
                                 std::optional<double> ratio_2d3d, int tile_hint) const {
  ServedResult out;
  if (!tiled()) {
    out.result = localizer_->Localize(rig, frame, mode, prior, cancelled, ratio_2d3d);
    return out;
  }
  TiledResult tiled = tiles_->Localize(rig, frame, mode, prior, cancelled, ratio_2d3d, tile_hint);
  out.result = std::move(tiled.result);
  for (const TileId& id : tiled.searched) out.tiles_searched.push_back(id.Name());
  out.tile_index = tiled.tile;
  if (tiled.tile >= 0) out.tile = tiles_->index().tiles[tiled.tile].id.Name();
  out.tiles_by_prior = tiled.by_prior;
  return out;
}

void ToProto(const ServedResult& served, double timestamp, bool return_inliers, v1::LocalizeResponse* out) {
  ToProto(served.result, timestamp, return_inliers, out);
  for (const std::string& tile : served.tiles_searched) out->add_tiles_searched(tile);
  out->set_tiles_by_prior(served.tiles_by_prior);
  out->set_tile(served.tile);
}

void ServedMap::DescribeAndWarmUp() {
  info_.set_map_file_version(kMapFileVersion);
  // The file's name only: a client learns nothing of the server's file system.
  info_.set_map_path(std::filesystem::path(path_).filename().string());
  info_.set_map_id(id_);
  info_.set_generation(generation_);
  const Timer timer;
  WarmUp();
  warmup_ms_ = timer.ElapsedMs();
}

void ServedMap::WarmUp() const { tiled() ? tiles_->WarmUp() : localizer_->WarmUp(); }

MapStore::MapStore(std::shared_ptr<const ServedMap> initial) : current_(std::move(initial)) {
  RIGLOC_ASSERT(current_ != nullptr);
}

std::shared_ptr<const ServedMap> MapStore::Current() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return current_;
}

std::shared_ptr<const ServedMap> MapStore::Swap(std::shared_ptr<const ServedMap> next) {
  RIGLOC_ASSERT(next != nullptr);
  std::lock_guard<std::mutex> lock(mutex_);
  current_.swap(next);
  return next;
}

}  // namespace rigloc

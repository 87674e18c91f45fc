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

std::shared_ptr<const ServedMap> ServedMap::Load(const std::string& path,
                                                 const LocalizerOptions& options,
                                                 uint64_t generation) {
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
      localizer_(*map_, options, std::move(index)),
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
  info_.set_map_file_version(kMapFileVersion);
  // The file's name only: a client learns nothing of the server's file system.
  info_.set_map_path(std::filesystem::path(path_).filename().string());
  info_.set_map_id(id_);
  info_.set_generation(generation_);
  const Timer timer;
  WarmUp();
  warmup_ms_ = timer.ElapsedMs();
}

void ServedMap::WarmUp() const { localizer_.WarmUp(); }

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

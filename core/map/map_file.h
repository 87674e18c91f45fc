// The rigloc map file (docs/FORMATS.md): "RGLM", uint32 version, uint32 section count, a table of
// (fourcc tag, uint64 offset, uint64 size, uint32 CRC-32) and the sections. Written atomically.
// Readers check magic, version, the section table, every checksum and the consistency of the parts,
// and name the file and section in their errors.
#pragma once

#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

#include "core/map/map.h"

namespace rigloc {

// Version 2 added the word-assignment method to WORD; version 1 files are still read (FLANN).
constexpr uint32_t kMapFileVersion = 2;

std::string SerializeMap(const Map& map);

// The sections of a map file's bytes, in file order: (tag, size in bytes). Throws InputError as
// DeserializeMap does for a bad header or section table.
std::vector<std::pair<std::string, uint64_t>> MapFileSections(const std::string& bytes, const std::string& what);

// Vocabularies already read, by content: the tiles of a city share one vocabulary (issue 18),
// whose assignment index (a k-means of its words) is then built once, not once per tile, and
// held once. Thread-safe; a vocabulary being built holds back other readers of the cache.
class VocabularyCache {
 public:
  // The cached vocabulary with exactly these centroids and parameters, else a new one (then
  // cached).
  Vocabulary Get(RowMatrixXf centroids, int flann_checks, int flann_branching, WordAssignment assignment,
                 int coarse_candidates);
  size_t size() const;

 private:
  mutable std::mutex mutex_;
  std::vector<Vocabulary> vocabularies_;
};

// With a `cache`, the map's vocabulary comes from it when an equal one was read before.
Map DeserializeMap(const std::string& bytes, const std::string& what, VocabularyCache* cache = nullptr);

// Only a map file's metadata (section META), read from its head: the header, the section table
// (every section within `path`'s size) and META's checksum are checked, the other sections are
// not read. Throws InputError as DeserializeMap does.
std::map<std::string, std::string> ReadMapFileMetadata(const std::string& path);

void WriteMapFile(const std::string& path, const Map& map);
Map ReadMapFile(const std::string& path);

}  // namespace rigloc

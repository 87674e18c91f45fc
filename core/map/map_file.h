// The rigloc map file (docs/FORMATS.md): "RGLM", uint32 version, uint32 section count, a table of
// (fourcc tag, uint64 offset, uint64 size, uint32 CRC-32) and the sections. Written atomically.
// Readers check magic, version, the section table, every checksum and the consistency of the parts,
// and name the file and section in their errors.
#pragma once

#include <cstdint>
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
Map DeserializeMap(const std::string& bytes, const std::string& what);

void WriteMapFile(const std::string& path, const Map& map);
Map ReadMapFile(const std::string& path);

}  // namespace rigloc

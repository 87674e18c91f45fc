#include "core/map/map_file.h"

#include <algorithm>
#include <cstring>
#include <fstream>

#include "core/io/binary_io.h"
#include "core/util/crc32.h"
#include "core/types/features.h"

namespace rigloc {
namespace {

constexpr char kMagic[4] = {'R', 'G', 'L', 'M'};
constexpr size_t kHeaderSize = 4 + 4 + 4;
constexpr size_t kTableEntrySize = 4 + 8 + 8 + 4;

// Section tags.
constexpr const char* kMeta = "META";  // metadata key/value strings
constexpr const char* kImgs = "IMGS";  // mapping images
constexpr const char* kPnts = "PNTS";  // points and their ids
constexpr const char* kCovi = "COVI";  // point -> images CSR
constexpr const char* kWord = "WORD";  // vocabulary centroids and FLANN parameters
constexpr const char* kPqcb = "PQCB";  // PQ codebooks
constexpr const char* kInvf = "INVF";  // inverted file
constexpr const char* kNbrs = "NBRS";  // optional: stored co-visible neighbour lists

// LEB128 varints for the neighbour lists (ascending ids: small gaps, mostly 1-2 bytes).
void PutVarint(ByteWriter& w, uint64_t value) {
  while (value >= 0x80) {
    w.Put<uint8_t>(static_cast<uint8_t>(value | 0x80));
    value >>= 7;
  }
  w.Put<uint8_t>(static_cast<uint8_t>(value));
}

struct Section {
  std::string tag;
  std::string bytes;
};

}  // namespace

std::string SerializeMap(const Map& map) {
  std::vector<Section> sections;
  {
    ByteWriter w;
    w.Put<uint64_t>(map.metadata.size());
    for (const auto& [key, value] : map.metadata) {
      w.PutString(key);
      w.PutString(value);
    }
    sections.push_back({kMeta, w.data()});
  }
  {
    ByteWriter w;
    w.Put<uint64_t>(map.images.size());
    for (const auto& image : map.images) {
      w.Put<uint32_t>(image.colmap_image_id);
      w.PutString(image.name);
      const auto& q = image.cam_from_world.rotation;
      const auto& t = image.cam_from_world.translation;
      for (double v : {q.w(), q.x(), q.y(), q.z(), t.x(), t.y(), t.z()}) w.Put<double>(v);
    }
    sections.push_back({kImgs, w.data()});
  }
  {
    ByteWriter w;
    w.Put<uint64_t>(map.num_points());
    for (const auto& point : map.points_in_world) w.PutBytes(point.data(), 3 * sizeof(double));
    w.PutVector(map.point_ids);
    sections.push_back({kPnts, w.data()});
  }
  {
    ByteWriter w;
    w.PutVector(map.point_image_offsets);
    w.PutVector(map.point_images);
    sections.push_back({kCovi, w.data()});
  }
  {
    ByteWriter w;
    const auto& centroids = map.vocabulary.centroids();
    w.Put<uint64_t>(centroids.rows());
    w.Put<uint64_t>(centroids.cols());
    w.Put<int32_t>(map.vocabulary.flann_checks());
    w.Put<int32_t>(map.vocabulary.flann_branching());
    w.Put<int32_t>(static_cast<int32_t>(map.vocabulary.assignment()));
    w.Put<int32_t>(map.vocabulary.coarse_candidates());
    w.PutBytes(centroids.data(), centroids.size() * sizeof(float));
    sections.push_back({kWord, w.data()});
  }
  {
    ByteWriter w;
    w.Put<int32_t>(map.pq.dim());
    w.Put<int32_t>(map.pq.num_subspaces());
    w.PutVector(map.pq.codebooks());
    sections.push_back({kPqcb, w.data()});
  }
  {
    ByteWriter w;
    w.PutVector(map.word_offsets);
    w.PutVector(map.entry_points);
    w.PutVector(map.entry_codes);
    sections.push_back({kInvf, w.data()});
  }
  if (map.stored_num_neighbors > 0) {
    // int32 per-point count, uint64 points, uint64 neighbours in all, uint8 ranks present;
    // then per point: varint count, varint first id, varint gaps minus one, and (ranks present)
    // a rank byte per neighbour.
    ByteWriter w;
    const bool ranks = !map.stored_neighbor_ranks.empty();
    w.Put<int32_t>(map.stored_num_neighbors);
    w.Put<uint64_t>(map.num_points());
    w.Put<uint64_t>(map.stored_neighbors.size());
    w.Put<uint8_t>(ranks ? 1 : 0);
    for (size_t p = 0; p < map.num_points(); ++p) {
      const uint32_t begin = map.stored_neighbor_offsets[p], end = map.stored_neighbor_offsets[p + 1];
      PutVarint(w, end - begin);
      for (uint32_t k = begin; k < end; ++k)
        PutVarint(w, k == begin ? map.stored_neighbors[k] : map.stored_neighbors[k] - map.stored_neighbors[k - 1] - 1);
      if (ranks) w.PutBytes(map.stored_neighbor_ranks.data() + begin, end - begin);
    }
    sections.push_back({kNbrs, w.data()});
  }

  ByteWriter out;
  out.PutBytes(kMagic, 4);
  out.Put<uint32_t>(kMapFileVersion);
  out.Put<uint32_t>(static_cast<uint32_t>(sections.size()));
  uint64_t offset = kHeaderSize + kTableEntrySize * sections.size();
  for (const auto& section : sections) {
    out.PutBytes(section.tag.data(), 4);
    out.Put<uint64_t>(offset);
    out.Put<uint64_t>(section.bytes.size());
    out.Put<uint32_t>(Crc32(0, section.bytes.data(), section.bytes.size()));
    offset += section.bytes.size();
  }
  for (const auto& section : sections) out.PutBytes(section.bytes.data(), section.bytes.size());
  return out.data();
}

namespace {

// A section's bytes (a view into the file's).
struct SectionBytes {
  const char* data;
  size_t size;
};

struct TableEntry {
  std::string tag;
  uint64_t offset = 0, size = 0;
  uint32_t crc = 0;
};

// The number of sections from the header (magic, version, count) in `head`, which holds at least
// the file's first bytes up to kHeaderSize when the file has them; the file is `file_size` bytes.
uint32_t ReadHeader(const char* head, uint64_t file_size, const std::string& what, uint32_t* version_out) {
  RIGLOC_CHECK_INPUT(file_size >= kHeaderSize, what, ": ", file_size,
                     " bytes are too short for a rigloc map (truncated?)");
  ByteReader header(head, kHeaderSize, what);
  char magic[4];
  header.GetBytes(magic, 4);
  RIGLOC_CHECK_INPUT(std::memcmp(magic, kMagic, 4) == 0, what, ": not a rigloc map file (magic is not RGLM)");
  const auto version = *version_out = header.Get<uint32_t>();
  RIGLOC_CHECK_INPUT(version == 1 || version == kMapFileVersion, what, ": map version ", version,
                     " is not supported (this build reads versions 1 to ", kMapFileVersion, ")");
  const auto num_sections = header.Get<uint32_t>();
  RIGLOC_CHECK_INPUT(num_sections < 1024 && kHeaderSize + kTableEntrySize * num_sections <= file_size, what,
                     ": section count ", num_sections, " is implausible (corrupted header, or truncated)");
  return num_sections;
}

// The section table (`table`: the bytes after the header), every section within the file.
std::vector<TableEntry> ReadTable(const char* table, uint32_t num_sections, uint64_t file_size,
                                  const std::string& what) {
  ByteReader reader(table, kTableEntrySize * num_sections, what);
  std::vector<TableEntry> entries(num_sections);
  for (TableEntry& entry : entries) {
    char tag_bytes[4];
    reader.GetBytes(tag_bytes, 4);
    entry.tag.assign(tag_bytes, 4);
    entry.offset = reader.Get<uint64_t>();
    entry.size = reader.Get<uint64_t>();
    entry.crc = reader.Get<uint32_t>();
    RIGLOC_CHECK_INPUT(entry.offset <= file_size && entry.size <= file_size - entry.offset, what, ": section ",
                       entry.tag, " (", entry.size, " bytes at ", entry.offset,
                       ") runs past the end of the file (truncated)");
  }
  return entries;
}

// The header: magic, version, and the section table, every section's bounds and checksum
// checked.
std::map<std::string, SectionBytes> ReadSectionTable(const std::string& bytes, const std::string& what,
                                                     uint32_t* version_out) {
  const std::string head = bytes.substr(0, kHeaderSize);
  const uint32_t num_sections = ReadHeader(head.data(), bytes.size(), what, version_out);
  std::map<std::string, SectionBytes> sections;
  for (const TableEntry& entry : ReadTable(bytes.data() + kHeaderSize, num_sections, bytes.size(), what)) {
    RIGLOC_CHECK_INPUT(ChecksumMatches(Crc32(0, bytes.data() + entry.offset, entry.size), entry.crc), what,
                       ": section ", entry.tag, " fails its checksum (corrupted)");
    sections[entry.tag] = {bytes.data() + entry.offset, static_cast<size_t>(entry.size)};
  }
  return sections;
}

std::map<std::string, std::string> ReadMetadata(ByteReader& r) {
  std::map<std::string, std::string> metadata;
  const auto count = r.Get<uint64_t>();
  RIGLOC_CHECK_INPUT(count <= r.remaining(), r.what(), ": implausible entry count ", count);
  for (uint64_t i = 0; i < count; ++i) {
    std::string key = r.GetString();
    metadata[key] = r.GetString();
  }
  return metadata;
}

std::vector<MapImage> ReadImages(ByteReader& r) {
  std::vector<MapImage> images;
  const auto count = r.Get<uint64_t>();
  // An image takes at least 68 bytes (id, name length, pose): a bound before the allocation.
  RIGLOC_CHECK_INPUT(count <= r.remaining() / 68, r.what(), ": implausible image count ", count);
  images.resize(count);
  for (auto& image : images) {
    image.colmap_image_id = r.Get<uint32_t>();
    image.name = r.GetString();
    double v[7];
    for (double& x : v) x = r.Get<double>();
    const Eigen::Quaterniond rotation(v[0], v[1], v[2], v[3]);
    RIGLOC_CHECK_INPUT(rotation.norm() > 1e-9 && rotation.coeffs().allFinite(), r.what(),
                       ": image '", image.name, "' has an invalid rotation");
    image.cam_from_world = Rigid3d(rotation, Eigen::Vector3d(v[4], v[5], v[6]));
  }
  return images;
}

Vocabulary ReadVocabulary(ByteReader& r, uint32_t version, VocabularyCache* cache) {
  const auto rows = r.Get<uint64_t>();
  const auto cols = r.Get<uint64_t>();
  const auto checks = r.Get<int32_t>();
  const auto branching = r.Get<int32_t>();
  WordAssignment assignment = WordAssignment::kFlann;
  int32_t coarse_candidates = 3;
  if (version >= 2) {
    const auto method = r.Get<int32_t>();
    RIGLOC_CHECK_INPUT(method >= 0 && method <= 2, r.what(), ": word assignment method ", method,
                       " is unknown");
    assignment = static_cast<WordAssignment>(method);
    coarse_candidates = r.Get<int32_t>();
    RIGLOC_CHECK_INPUT(coarse_candidates >= 1 && coarse_candidates <= 1024, r.what(),
                       ": coarse_candidates ", coarse_candidates, " is out of range");
  }
  RIGLOC_CHECK_INPUT(cols == kDescriptorDim && rows >= 2 && rows <= r.remaining() / (cols * 4), r.what(),
                     ": vocabulary of ", rows, " x ", cols, " does not fit or is not 128-D");
  RIGLOC_CHECK_INPUT(checks >= 1 && branching >= 2, r.what(), ": invalid FLANN parameters");
  RowMatrixXf centroids(rows, cols);
  r.GetBytes(centroids.data(), rows * cols * sizeof(float));
  RIGLOC_CHECK_INPUT(centroids.allFinite(), r.what(), ": vocabulary is not finite");
  if (cache) return cache->Get(std::move(centroids), checks, branching, assignment, coarse_candidates);
  return Vocabulary(std::move(centroids), checks, branching, assignment, coarse_candidates);
}

ProductQuantizer ReadQuantizer(ByteReader& r) {
  const auto dim = r.Get<int32_t>();
  const auto num_subspaces = r.Get<int32_t>();
  RIGLOC_CHECK_INPUT(dim == kDescriptorDim && num_subspaces > 0 && num_subspaces <= kDescriptorDim &&
                         dim % num_subspaces == 0,
                     r.what(), ": invalid product quantizer (dim ", dim, ", ", num_subspaces,
                     " sub-spaces)");
  return ProductQuantizer(dim, num_subspaces, r.GetVector<float>());
}

}  // namespace

std::vector<std::pair<std::string, uint64_t>> MapFileSections(const std::string& bytes, const std::string& what) {
  uint32_t version = 0;
  const std::map<std::string, SectionBytes> sections = ReadSectionTable(bytes, what, &version);
  std::vector<std::pair<std::string, uint64_t>> out;
  for (const auto& [tag, section] : sections) out.push_back({tag, section.size});
  std::sort(out.begin(), out.end(), [&](const auto& a, const auto& b) {
    return sections.at(a.first).data < sections.at(b.first).data;
  });
  return out;
}

Vocabulary VocabularyCache::Get(RowMatrixXf centroids, int flann_checks, int flann_branching,
                                WordAssignment assignment, int coarse_candidates) {
  const std::lock_guard<std::mutex> lock(mutex_);
  for (const Vocabulary& known : vocabularies_) {
    const RowMatrixXf& c = known.centroids();
    if (known.flann_checks() == flann_checks && known.flann_branching() == flann_branching &&
        known.assignment() == assignment && known.coarse_candidates() == coarse_candidates &&
        c.rows() == centroids.rows() && c.cols() == centroids.cols() &&
        std::memcmp(c.data(), centroids.data(), sizeof(float) * c.size()) == 0)
      return known;
  }
  vocabularies_.push_back(Vocabulary(std::move(centroids), flann_checks, flann_branching, assignment, coarse_candidates));
  return vocabularies_.back();
}

size_t VocabularyCache::size() const {
  const std::lock_guard<std::mutex> lock(mutex_);
  return vocabularies_.size();
}

std::map<std::string, std::string> ReadMapFileMetadata(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  RIGLOC_CHECK_INPUT(in.good(), path, ": cannot open");
  in.seekg(0, std::ios::end);
  const auto file_size = static_cast<uint64_t>(in.tellg());
  in.seekg(0);
  auto read = [&](uint64_t offset, uint64_t size) {
    std::string bytes(size, '\0');
    in.seekg(static_cast<std::streamoff>(offset));
    in.read(bytes.data(), static_cast<std::streamsize>(size));
    RIGLOC_CHECK_INPUT(in.good(), path, ": cannot read ", size, " bytes at ", offset);
    return bytes;
  };
  std::string head = read(0, std::min<uint64_t>(file_size, kHeaderSize));
  head.resize(kHeaderSize, '\0');
  uint32_t version = 0;
  const uint32_t num_sections = ReadHeader(head.data(), file_size, path, &version);
  const std::string table = read(kHeaderSize, kTableEntrySize * num_sections);
  std::map<std::string, std::string> metadata;
  bool found = false;
  for (const TableEntry& entry : ReadTable(table.data(), num_sections, file_size, path)) {
    if (entry.tag != kMeta) continue;
    const std::string bytes = read(entry.offset, entry.size);
    RIGLOC_CHECK_INPUT(ChecksumMatches(Crc32(0, bytes.data(), bytes.size()), entry.crc), path, ": section ",
                       entry.tag, " fails its checksum (corrupted)");
    ByteReader r(bytes.data(), bytes.size(), path + " section " + kMeta);
    metadata = ReadMetadata(r);
    found = true;
  }
  RIGLOC_CHECK_INPUT(found, path, ": section ", kMeta, " is missing");
  return metadata;
}

Map DeserializeMap(const std::string& bytes, const std::string& what, VocabularyCache* cache) {
  uint32_t version = 0;
  const std::map<std::string, SectionBytes> sections = ReadSectionTable(bytes, what, &version);
  auto section = [&](const char* tag) {
    const auto it = sections.find(tag);
    RIGLOC_CHECK_INPUT(it != sections.end(), what, ": section ", tag, " is missing");
    return ByteReader(it->second.data, it->second.size, what + " section " + tag);
  };
  Map map;
  {
    auto r = section(kMeta);
    map.metadata = ReadMetadata(r);
  }
  {
    auto r = section(kImgs);
    map.images = ReadImages(r);
  }
  {
    auto r = section(kPnts);
    const auto count = r.Get<uint64_t>();
    // Counts are divided into the size, not multiplied: a corrupted count can wrap around.
    RIGLOC_CHECK_INPUT(count <= r.remaining() / 24, r.what(), ": ", count,
                       " points do not fit in the section");
    map.points_in_world.resize(count);
    for (auto& point : map.points_in_world) r.GetBytes(point.data(), 3 * sizeof(double));
    map.point_ids = r.GetVector<uint64_t>();
  }
  {
    auto r = section(kCovi);
    map.point_image_offsets = r.GetVector<uint32_t>();
    map.point_images = r.GetVector<uint32_t>();
  }
  {
    auto r = section(kWord);
    map.vocabulary = ReadVocabulary(r, version, cache);
  }
  {
    auto r = section(kPqcb);
    map.pq = ReadQuantizer(r);
  }
  {
    auto r = section(kInvf);
    map.word_offsets = r.GetVector<uint32_t>();
    map.entry_points = r.GetVector<uint32_t>();
    map.entry_codes = r.GetVector<uint8_t>();
  }
  if (const auto it = sections.find(kNbrs); it != sections.end()) {
    ByteReader r(it->second.data, it->second.size, what + " section " + kNbrs);
    const auto per_point = r.Get<int32_t>();
    const auto points = r.Get<uint64_t>();
    const auto total = r.Get<uint64_t>();
    const auto ranks = r.Get<uint8_t>();
    RIGLOC_CHECK_INPUT(per_point > 0 && per_point <= 100000, r.what(), ": ", per_point,
                       " neighbours per point is out of range (1 to 100000)");
    RIGLOC_CHECK_INPUT(points == map.num_points(), r.what(), ": lists for ", points,
                       " points, the map has ", map.num_points());
    // Each neighbour takes at least a byte (and a rank byte): a bound before the reservation.
    RIGLOC_CHECK_INPUT(total <= r.remaining() / (ranks ? 2 : 1), r.what(), ": ", total,
                       " neighbours do not fit in the section");
    RIGLOC_CHECK_INPUT(ranks <= 1 && (!ranks || per_point <= 256), r.what(),
                       ": rank bytes flag ", int{ranks}, " for ", per_point,
                       " neighbours per point (ranks need at most 256)");
    map.stored_num_neighbors = per_point;
    map.stored_neighbor_offsets.assign(1, 0);
    map.stored_neighbor_offsets.reserve(points + 1);
    map.stored_neighbors.reserve(total);
    if (ranks) map.stored_neighbor_ranks.reserve(total);
    // The lists straight from the bytes (30 M neighbours for 150k points: a ByteReader call per
    // byte took 0.4 s).
    const auto* at = reinterpret_cast<const uint8_t*>(it->second.data) + r.offset();
    const auto* const end = reinterpret_cast<const uint8_t*>(it->second.data) + it->second.size;
    auto varint = [&](uint64_t p) {
      uint64_t value = 0;
      for (int shift = 0; shift < 64; shift += 7) {
        RIGLOC_CHECK_INPUT(at < end, r.what(), ": the list of point ", p, " runs past the end (truncated)");
        const uint8_t byte = *at++;
        value |= static_cast<uint64_t>(byte & 0x7F) << shift;
        if (!(byte & 0x80)) return value;
      }
      ThrowInputError(r.what(), ": a varint of point ", p, "'s list runs past 64 bits (corrupted)");
    };
    for (uint64_t p = 0; p < points; ++p) {
      const uint64_t count = varint(p);
      RIGLOC_CHECK_INPUT(count <= static_cast<uint64_t>(per_point) &&
                             map.stored_neighbors.size() + count <= total,
                         r.what(), ": point ", p, " has ", count, " neighbours (at most ", per_point,
                         ", ", total, " in all)");
      uint64_t id = 0;
      for (uint64_t k = 0; k < count; ++k) {
        const uint64_t step = varint(p);
        id = k == 0 ? step : id + step + 1;
        RIGLOC_CHECK_INPUT(id < points, r.what(), ": point ", p, " names neighbour ", id, " of ", points);
        map.stored_neighbors.push_back(static_cast<uint32_t>(id));
      }
      if (ranks) {
        RIGLOC_CHECK_INPUT(static_cast<uint64_t>(end - at) >= count, r.what(), ": the ranks of point ", p,
                           " run past the end (truncated)");
        map.stored_neighbor_ranks.insert(map.stored_neighbor_ranks.end(), at, at + count);
        at += count;
      }
      map.stored_neighbor_offsets.push_back(static_cast<uint32_t>(map.stored_neighbors.size()));
    }
    RIGLOC_CHECK_INPUT(at == end && map.stored_neighbors.size() == total, r.what(), ": ",
                       map.stored_neighbors.size(), " neighbours of the ", total, " stated, ",
                       end - at, " bytes after the last list");
  }
  map.CheckConsistency(what);
  return map;
}

void WriteMapFile(const std::string& path, const Map& map) {
  WriteFileAtomically(path, SerializeMap(map));
}

Map ReadMapFile(const std::string& path) { return DeserializeMap(ReadFileBytes(path), path); }

}  // namespace rigloc

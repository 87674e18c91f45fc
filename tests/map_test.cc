#include <gtest/gtest.h>

#include <cstring>
#include <sqlite3.h>

#include <algorithm>
#include <filesystem>
#include <functional>

#include "core/io/binary_io.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/util/crc32.h"
#include "core/map/map_index.h"
#include "core/util/error.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

using test::ExpectInputError;

TEST(MapBuilderTest, BuildsConsistentMapFromSyntheticReconstruction) {
  const auto& small = test::GetSmallWorld();
  const Map& map = small.map;
  EXPECT_EQ(map.num_points(), small.world.model.points3D.size());
  EXPECT_EQ(map.images.size(), small.world.model.images.size());
  EXPECT_EQ(map.num_words(), 512u);
  EXPECT_GE(map.num_entries(), map.num_points());
  const MapStats stats = ComputeMapStats(map);
  // Clustered descriptors make list sizes unbalanced.
  EXPECT_GT(stats.list_size_max, 3 * stats.list_size_median);
  EXPECT_GT(stats.covisibility_mean, 2.0);
  // Every point's observing images include one that really saw it in the model.
  const auto& model = small.world.model;
  size_t p = 0;
  for (const auto& [id, point] : model.points3D) {
    ASSERT_EQ(map.point_ids[p], id);
    EXPECT_EQ(map.point_image_offsets[p + 1] - map.point_image_offsets[p] > 0, !point.track.empty());
    ++p;
  }
}

// The grid search is an accelerator: it must give exactly the enumeration's neighbour lists,
// for a neighbour count most points reach inside their cells and for one few do (fallbacks).
TEST(MapIndexTest, GridNeighboursEqualEnumeratedOnes) {
  // A copy without the lists the map stores: searched.
  Map map = DeserializeMap(SerializeMap(test::GetSmallWorld().map), "copy");
  StoreNeighbors(MapIndex(), &map);
  for (int num_neighbors : {20, 200}) {
    const MapIndex grid = BuildMapIndex(map, num_neighbors, 2, NeighborSearch::kGrid);
    const MapIndex enumerated = BuildMapIndex(map, num_neighbors, 2, NeighborSearch::kEnumerate);
    ASSERT_EQ(grid.neighbor_offsets, enumerated.neighbor_offsets) << num_neighbors << " neighbours";
    EXPECT_EQ(grid.neighbors, enumerated.neighbors) << num_neighbors << " neighbours";
    size_t full = 0;
    for (size_t p = 0; p < map.num_points(); ++p)
      full += grid.neighbor_offsets[p + 1] - grid.neighbor_offsets[p] == static_cast<uint32_t>(num_neighbors);
    std::printf("%d neighbours: %zu of %zu points have a full list\n", num_neighbors, full, map.num_points());
    EXPECT_GT(full, 0u);
    for (size_t p = 0; p < map.num_points(); p += 101)
      for (uint32_t i = grid.neighbor_offsets[p]; i < grid.neighbor_offsets[p + 1]; ++i)
        EXPECT_TRUE(Covisible(map, static_cast<uint32_t>(p), grid.neighbors[i]));
  }
}

// A map stores its co-visible neighbour lists (issue 18, fast start): the index from them is the
// searched one, through the file too; another neighbour count is searched; lists that are not the
// map's (unsorted, out of range, too long, for other points) are refused naming the section.
TEST(MapIndexTest, StoredNeighboursGiveTheSearchedIndex) {
  const auto& small = test::GetSmallWorld();
  const Map& map = small.map;
  ASSERT_EQ(map.stored_num_neighbors, 200);  // BuildMap stores them by default
  Map bare = DeserializeMap(SerializeMap(map), "copy");
  StoreNeighbors(MapIndex(), &bare);
  EXPECT_EQ(bare.stored_num_neighbors, 0);
  EXPECT_TRUE(bare.stored_neighbors.empty());
  const MapIndex searched = BuildMapIndex(bare, 200, 2);
  const MapIndex stored = BuildMapIndex(map, 200, 2);
  EXPECT_FALSE(searched.neighbors_from_map);
  EXPECT_TRUE(stored.neighbors_from_map);
  EXPECT_EQ(stored.neighbor_offsets, searched.neighbor_offsets);
  EXPECT_EQ(stored.neighbors, searched.neighbors);
  EXPECT_EQ(stored.point_entries, searched.point_entries);
  EXPECT_FALSE(BuildMapIndex(map, 20, 2).neighbors_from_map);
  EXPECT_EQ(map.stored_neighbor_ranks.size(), map.stored_neighbors.size());
  // Without the ranks (more than 256 per point), the lists are sorted at load: the same index.
  Map unranked = DeserializeMap(SerializeMap(map), "copy");
  unranked.stored_neighbor_ranks.clear();
  const MapIndex sorted = BuildMapIndex(DeserializeMap(SerializeMap(unranked), "unranked"), 200, 2);
  EXPECT_TRUE(sorted.neighbors_from_map);
  EXPECT_EQ(sorted.neighbors, searched.neighbors);
  const Map read = ReadMapFile(small.map_path);
  EXPECT_EQ(read.stored_num_neighbors, 200);
  EXPECT_EQ(read.stored_neighbor_offsets, map.stored_neighbor_offsets);
  EXPECT_EQ(read.stored_neighbors, map.stored_neighbors);
  EXPECT_EQ(BuildMapIndex(read, 200, 2).neighbors, searched.neighbors);
  // A map without the section reads as before.
  EXPECT_EQ(DeserializeMap(SerializeMap(bare), "bare").stored_num_neighbors, 0);

  auto refused = [&](const std::function<void(Map*)>& spoil, const std::string& expected) {
    Map spoilt = DeserializeMap(SerializeMap(map), "copy");
    spoil(&spoilt);
    ExpectInputError([&] { DeserializeMap(SerializeMap(spoilt), "spoilt.rlm"); }, {expected});
  };
  const uint32_t n = static_cast<uint32_t>(map.num_points());
  refused([&](Map* m) { m->stored_neighbors[0] = n; }, "section NBRS: point 0 names neighbour");
  Map unsorted = DeserializeMap(SerializeMap(map), "copy");
  std::swap(unsorted.stored_neighbors[0], unsorted.stored_neighbors[1]);
  ExpectInputError([&] { unsorted.CheckConsistency("unsorted.rlm"); },
                   {"unsorted.rlm: stored neighbours of point 0 are not ascending"});
  refused([&](Map* m) { m->stored_num_neighbors = 3; }, "point 0 has");
  refused([&](Map* m) { m->stored_num_neighbors = 0x7FFFFFFF; }, "neighbours per point is out of range");
  refused([&](Map* m) { m->stored_neighbor_ranks[1] = m->stored_neighbor_ranks[0]; },
          "stored neighbour ranks of point 0 are not a permutation");
  refused([&](Map* m) { m->stored_num_neighbors = 300; }, "ranks need at most 256");
  // Lists for other points than the map's: refused by the consistency check.
  Map short_lists = DeserializeMap(SerializeMap(map), "copy");
  short_lists.stored_neighbor_offsets.resize(n);
  ExpectInputError([&] { short_lists.CheckConsistency("short.rlm"); },
                   {"short.rlm: stored neighbours: " + std::to_string(n) + " offsets for " + std::to_string(n) + " points"});
}

TEST(MapFileTest, RoundTripPreservesEverything) {
  const auto& small = test::GetSmallWorld();
  const Map read = ReadMapFile(small.map_path);
  const Map& map = small.map;
  EXPECT_EQ(read.points_in_world, map.points_in_world);
  EXPECT_EQ(read.point_ids, map.point_ids);
  EXPECT_EQ(read.point_image_offsets, map.point_image_offsets);
  EXPECT_EQ(read.point_images, map.point_images);
  EXPECT_EQ(read.word_offsets, map.word_offsets);
  EXPECT_EQ(read.entry_points, map.entry_points);
  EXPECT_EQ(read.entry_codes, map.entry_codes);
  EXPECT_EQ(read.pq.codebooks(), map.pq.codebooks());
  EXPECT_EQ(read.vocabulary.centroids(), map.vocabulary.centroids());
  EXPECT_EQ(read.metadata, map.metadata);
  ASSERT_EQ(read.images.size(), map.images.size());
  EXPECT_EQ(read.images.back().name, map.images.back().name);
  // The FLANN index rebuilt on load assigns every descriptor (not only the centroids) exactly as
  // the builder's did: approximate assignment must agree between map building and queries.
  for (int w = 0; w < 50; ++w)
    EXPECT_EQ(read.vocabulary.Assign(map.vocabulary.centroids().row(w * 7).data()), w * 7);
  const auto& frame = small.world.queries[1].traversal.frames[0];
  const size_t n = frame.cameras[0].size();
  ASSERT_GT(n, 50u);
  RowMatrixXf descriptors(n, 128);
  for (size_t i = 0; i < n; ++i)
    for (int k = 0; k < 128; ++k) descriptors(i, k) = frame.cameras[0].descriptors[i * 128 + k];
  std::vector<int> words_built(n), words_read(n);
  map.vocabulary.Assign(descriptors.data(), n, words_built.data());
  read.vocabulary.Assign(descriptors.data(), n, words_read.data());
  EXPECT_EQ(words_built, words_read);
  // Re-normalizing quaternions on read may change their last bit once; after that the format is a
  // fixed point: write(read(write(read(x)))) == write(read(x)).
  EXPECT_LT(RotationAngle(read.images[3].cam_from_world.rotation, map.images[3].cam_from_world.rotation), 1e-12);
  const std::string a = SerializeMap(read);
  const std::string b = SerializeMap(DeserializeMap(a, "re-read"));
  ASSERT_EQ(a.size(), b.size());
  const auto mismatch = std::mismatch(a.begin(), a.end(), b.begin());
  EXPECT_TRUE(mismatch.first == a.end()) << "first difference at byte " << (mismatch.first - a.begin());
}

TEST(MapBuilderTest, BuildIsDeterministic) {
  const auto& small = test::GetSmallWorld();
  MapBuilderOptions options;
  options.num_words = 512;
  options.kmeans_iterations = 8;
  options.num_threads = 2;
  options.geodetic_origin = MapGeodeticOrigin(small.map);
  ASSERT_TRUE(options.geodetic_origin.has_value());
  const Map again =
      BuildMap(small.folder + "/map/sparse", small.folder + "/map/database.db", options);
  EXPECT_TRUE(SerializeMap(again) == SerializeMap(small.map)) << "two builds differ";
}

TEST(MapTest, ConsistencyCheckRejectsPointsBeyondTheLocalFrame) {
  // Found by fuzz_map_file: a finite but absurd coordinate reached the co-visibility grid, whose
  // cell index cast was undefined behaviour.
  Map map = ReadMapFile(test::GetSmallWorld().map_path);
  map.points_in_world[3].x() = 7e98;
  ExpectInputError([&] { map.CheckConsistency("small map"); }, {"small map", "point 3", "10,000 km"});
}

TEST(MapTest, ConsistencyCheckNamesUnsortedCovisibility) {
  Map map = ReadMapFile(test::GetSmallWorld().map_path);
  map.CheckConsistency("small map");
  uint32_t p = 0;
  while (map.point_image_offsets[p + 1] - map.point_image_offsets[p] < 2) ++p;
  std::swap(map.point_images[map.point_image_offsets[p]], map.point_images[map.point_image_offsets[p] + 1]);
  ExpectInputError([&] { map.CheckConsistency("small map"); },
                   {"small map", "co-visibility images of point " + std::to_string(p), "ascending"});
}

TEST(MapFileTest, TruncatedAndCorruptedFilesGiveClearErrors) {
  const auto& small = test::GetSmallWorld();
  const std::string bytes = ReadFileBytes(small.map_path);
  const std::string dir = test::MakeTempDir("badmap");
  const std::string path = dir + "/bad.rlm";
  for (size_t length : {size_t(0), size_t(3), size_t(11), size_t(40), bytes.size() / 2, bytes.size() - 1}) {
    WriteFileAtomically(path, bytes.substr(0, length));
    ExpectInputError([&] { ReadMapFile(path); }, {"bad.rlm"});
  }
  WriteFileAtomically(path, bytes.substr(0, bytes.size() / 2));
  ExpectInputError([&] { ReadMapFile(path); }, {"bad.rlm", "truncated"});
  // A flipped byte in every part of the file is caught by a section checksum.
  for (size_t offset : {bytes.size() / 5, bytes.size() / 2, bytes.size() - 10}) {
    std::string corrupted = bytes;
    corrupted[offset] ^= 0x20;
    WriteFileAtomically(path, corrupted);
    ExpectInputError([&] { ReadMapFile(path); }, {"bad.rlm", "checksum"});
  }
  std::string wrong_magic = bytes;
  wrong_magic[0] = 'X';
  WriteFileAtomically(path, wrong_magic);
  ExpectInputError([&] { ReadMapFile(path); }, {"not a rigloc map file"});
  std::string wrong_version = bytes;
  wrong_version[4] = 99;
  WriteFileAtomically(path, wrong_version);
  ExpectInputError([&] { ReadMapFile(path); }, {"map version 99 is not supported"});
  ExpectInputError([&] { ReadMapFile(dir + "/missing.rlm"); }, {"missing.rlm", "cannot open"});
  // A point count that wraps around when multiplied by the 24 bytes of a point, in a section
  // whose checksum is right (a checksum is no defence against a crafted file): a clear error,
  // not a huge allocation.
  std::string wrapped = bytes;
  for (uint32_t s = 0; s < 64; ++s) {
    const size_t entry = 12 + s * 24;  // tag, offset, size, CRC after magic, version, count
    if (wrapped.compare(entry, 4, "PNTS") != 0) continue;
    uint64_t offset, size;
    std::memcpy(&offset, &wrapped[entry + 4], 8);
    std::memcpy(&size, &wrapped[entry + 12], 8);
    const uint64_t huge = (1ull << 62) + 1;  // 24 * huge == 24 (mod 2^64)
    std::memcpy(&wrapped[offset], &huge, 8);
    const uint32_t crc = Crc32(0, wrapped.data() + offset, size);
    std::memcpy(&wrapped[entry + 20], &crc, 4);
    break;
  }
  ASSERT_NE(wrapped, bytes);
  WriteFileAtomically(path, wrapped);
  ExpectInputError([&] { ReadMapFile(path); }, {"PNTS", "4611686018427387905 points do not fit"});
}

// The head of a map file (what a tiled map checks at start without reading its tiles), and
// vocabularies shared by content.
TEST(MapFileTest, MetadataFromTheHeadAndSharedVocabularies) {
  const auto& small = test::GetSmallWorld();
  const std::string bytes = ReadFileBytes(small.map_path);
  const Map map = ReadMapFile(small.map_path);
  EXPECT_EQ(ReadMapFileMetadata(small.map_path), map.metadata);
  const std::string dir = test::MakeTempDir("badhead");
  const std::string path = dir + "/bad.rlm";
  for (size_t length : {size_t(0), size_t(3), size_t(11), size_t(40), bytes.size() / 2}) {
    WriteFileAtomically(path, bytes.substr(0, length));
    ExpectInputError([&] { ReadMapFileMetadata(path); }, {"bad.rlm"});
  }
  WriteFileAtomically(path, bytes.substr(0, bytes.size() / 2));
  ExpectInputError([&] { ReadMapFileMetadata(path); }, {"bad.rlm", "truncated"});
  uint32_t sections = 0;
  std::memcpy(&sections, &bytes[8], 4);
  std::string corrupted = bytes;
  corrupted[12 + 24 * sections + 4] ^= 0x20;  // in META, the first section
  WriteFileAtomically(path, corrupted);
  ExpectInputError([&] { ReadMapFileMetadata(path); }, {"bad.rlm", "META", "checksum"});
  std::string wrong_magic = bytes;
  wrong_magic[0] = 'X';
  WriteFileAtomically(path, wrong_magic);
  ExpectInputError([&] { ReadMapFileMetadata(path); }, {"not a rigloc map file"});
  ExpectInputError([&] { ReadMapFileMetadata(dir + "/missing.rlm"); }, {"missing.rlm", "cannot open"});

  VocabularyCache cache;
  const Map first = DeserializeMap(bytes, "first", &cache);
  const Map second = DeserializeMap(bytes, "second", &cache);
  EXPECT_EQ(cache.size(), 1u);
  EXPECT_TRUE(first.vocabulary.SharesWith(second.vocabulary));
  EXPECT_FALSE(first.vocabulary.SharesWith(map.vocabulary));  // read without the cache
  // Other centroids are another vocabulary.
  Map other = map;
  RowMatrixXf centroids = map.vocabulary.centroids();
  centroids(0, 0) = centroids(0, 0) > 100 ? 0 : 255;
  other.vocabulary = Vocabulary(centroids, map.vocabulary.flann_checks(), map.vocabulary.flann_branching(),
                                map.vocabulary.assignment(), map.vocabulary.coarse_candidates());
  const Map third = DeserializeMap(SerializeMap(other), "third", &cache);
  EXPECT_EQ(cache.size(), 2u);
  EXPECT_FALSE(third.vocabulary.SharesWith(first.vocabulary));
  EXPECT_EQ(third.vocabulary.num_words(), first.vocabulary.num_words());
}

TEST(MapFileTest, WriteIsAtomic) {
  const auto& small = test::GetSmallWorld();
  const std::string dir = test::MakeTempDir("atomic");
  WriteMapFile(dir + "/m.rlm", small.map);
  for (const auto& entry : fs::directory_iterator(dir))
    EXPECT_EQ(entry.path().filename(), "m.rlm") << "temporary file left behind";
}

TEST(MapBuilderTest, BadInputsNameTheFileAndProblem) {
  const auto& small = test::GetSmallWorld();
  const std::string model = small.folder + "/map/sparse";
  const std::string database = small.folder + "/map/database.db";
  MapBuilderOptions options;
  options.num_words = 64;
  ExpectInputError([&] { BuildMap(model, small.folder + "/nope.db", options); },
                   {"nope.db", "does not exist"});
  ExpectInputError([&] { BuildMap(small.folder + "/nope", database, options); }, {"nope", "not a folder"});
  // A model image that the database lacks.
  const std::string dir = test::MakeTempDir("db-missing");
  fs::copy_file(database, dir + "/database.db");
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open((dir + "/database.db").c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "DELETE FROM images WHERE name = 'left/000003.png'", nullptr, nullptr,
                         nullptr),
            SQLITE_OK);
  sqlite3_close(raw);
  ExpectInputError([&] { BuildMap(model, dir + "/database.db", options); },
                   {"database.db", "image 'left/000003.png'", "is not in the database"});
  options.num_words = 1;
  ExpectInputError([&] { BuildMap(model, database, options); }, {"num_words = 1"});
  options.num_words = 64;
  options.pq_subspaces = 5;
  ExpectInputError([&] { BuildMap(model, database, options); }, {"pq_subspaces = 5"});
}

// The vocabulary sized to the map: a word per 8 points, nearest power of two, within [16, 2^20]
// and no more words than descriptors.
TEST(MapBuilderTest, WordsAreSizedToTheMap) {
  EXPECT_EQ(WordsForMap(4969, 50000), 512);    // the test world
  EXPECT_EQ(WordsForMap(17190, 200000), 2048);  // the demo map
  EXPECT_EQ(WordsForMap(1032, 10000), 128);     // a sparse car-rig map
  EXPECT_EQ(WordsForMap(4133, 14084), 512);     // fountain-P11's even images
  EXPECT_EQ(WordsForMap(10, 100), 16);
  EXPECT_EQ(WordsForMap(100000000, 1ull << 30), 1 << 20);
  EXPECT_EQ(WordsForMap(100000, 3000), 2048);   // capped by the descriptors
  MapBuilderOptions options;
  std::string error;
  EXPECT_TRUE(options.IsValid(&error)) << error;
  EXPECT_EQ(options.num_words, 0);
}

// CRC-32 (zlib's): the standard check value, and a running CRC continues across pieces.
TEST(Crc32Test, CheckValueAndContinuation) {
  const char* text = "123456789";
  EXPECT_EQ(Crc32(0, text, 9), 0xCBF43926u);
  EXPECT_EQ(Crc32(Crc32(0, text, 4), text + 4, 5), 0xCBF43926u);
  EXPECT_EQ(Crc32(0, text, 0), 0u);
}

}  // namespace
}  // namespace rigloc

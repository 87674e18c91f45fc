// Tiled maps (issue 18; docs/FORMATS.md, "Tile directory"): the index file and its bad records,
// tile selection by a prior on constructed cases, cutting a model, and a small city built as
// four tiles whose corner is the city's centre: a traversal crossing the borders localizes as
// well as against the untiled map, and a missing, truncated or foreign tile is refused at load.
#include <gtest/gtest.h>

#include <filesystem>
#include <functional>
#include <fstream>
#include <set>
#include <thread>

#include "core/io/binary_io.h"
#include "core/localizer/tiled_localizer.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/map/tiles.h"
#include "core/sim/world.h"
#include "core/util/crc32.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

TileIndex FourTiles() {
  TileIndex index;
  index.tile_size = 100;
  index.margin = 60;
  for (int x : {-1, 0})
    for (int y : {-1, 0}) index.tiles.push_back({{x, y}, "tile_" + TileId{x, y}.Name() + ".rlm", 10, 20, 0xabcdef01});
  return index;
}

TEST(TilesTest, APriorAtACornerSelectsTheFourTilesThere) {
  const TileIndex index = FourTiles();
  EXPECT_EQ(index.TilesNear({0, 0}, 5).size(), 4u);
  EXPECT_EQ(index.TilesNear({1, 1}, 0.5).size(), 1u);
  // Nearest first: the square holding the centre leads, then the ones within reach.
  const auto near = index.TilesNear({-10, 3}, 5);
  ASSERT_EQ(near.size(), 2u);
  EXPECT_EQ(index.tiles[near[0]].id, (TileId{-1, 0}));
  EXPECT_EQ(index.tiles[near[1]].id, (TileId{-1, -1}));  // 3 m away; (0, 0) is 10 m away
  EXPECT_TRUE(index.TilesNear({-150, -150}, 60).empty());   // 70.7 m from the corner (-100, -100)
  EXPECT_EQ(index.TilesNear({-150, -150}, 75).size(), 1u);
  EXPECT_TRUE(index.TilesNear({-250, 0}, 50).empty());       // outside the city
  EXPECT_EQ(index.TileAt({-0.1, 99.9}), (TileId{-1, 0}));
}

// Regions of 2 x 2 tiles of 100 m: a position's region on constructed cases (a corner of four
// regions, negative coordinates), the tiles each holds, bad names.
TEST(TilesTest, RegionsAreBlocksOfTilesNamedByPosition) {
  EXPECT_EQ(Region::At({10, 10}, 100, 2).Name(), "r0_0");
  EXPECT_EQ(Region::At({199.9, 0}, 100, 2).Name(), "r0_0");
  EXPECT_EQ(Region::At({200, 0}, 100, 2).Name(), "r1_0");
  EXPECT_EQ(Region::At({-0.1, -0.1}, 100, 2).Name(), "r-1_-1");
  EXPECT_EQ(Region::At({-200, 399}, 100, 2).Name(), "r-1_1");
  const Region r = Region::Parse("r-1_0", 2, "--region");
  EXPECT_TRUE(r.Holds({-1, 0}));
  EXPECT_TRUE(r.Holds({-2, 1}));
  EXPECT_FALSE(r.Holds({-3, 0}));
  EXPECT_FALSE(r.Holds({0, 0}));
  EXPECT_FALSE(r.Holds({-1, 2}));
  EXPECT_TRUE(Region().Holds({7, -9}));  // no region: every tile
  for (const char* bad : {"r0", "x0_y0", "r0_0x", "r 0_0", "r00_1", "", "r+1_0"}) {
    try {
      Region::Parse(bad, 2, "--region");
      ADD_FAILURE() << "'" << bad << "' was taken";
    } catch (const InputError& error) {
      EXPECT_NE(std::string(error.what()).find("is not a region name"), std::string::npos) << error.what();
    }
  }
  EXPECT_THROW(Region::Parse("r0_0", 0, "--region-tiles"), InputError);

  // Where a vehicle belongs: tiles (0, 0) and (2, 0) of 100 m in regions of one tile, no tile
  // (1, 0) between them (too few points): the nearest tile's region, with 20 m of hysteresis.
  TileIndex city;
  city.tile_size = 100;
  city.tiles.resize(2);
  city.tiles[0].id = {0, 0};
  city.tiles[1].id = {2, 0};
  const Region west{1, 0, 0}, east{1, 2, 0};
  EXPECT_EQ(RegionFor(city, west, {50, 50}, 20).Name(), "r0_0");    // in its own tile
  EXPECT_EQ(RegionFor(city, west, {140, 50}, 20).Name(), "r0_0");   // 40 m out, 60 m from the east's
  EXPECT_EQ(RegionFor(city, west, {155, 50}, 20).Name(), "r0_0");   // 55 / 45 m: within the hysteresis
  EXPECT_EQ(RegionFor(city, west, {170, 50}, 20).Name(), "r2_0");   // 70 / 30 m
  EXPECT_EQ(RegionFor(city, east, {145, 50}, 20).Name(), "r2_0");   // 45 / 55 m: back only past the hysteresis
  EXPECT_EQ(RegionFor(city, east, {115, 50}, 20).Name(), "r0_0");
  EXPECT_EQ(RegionFor(city, Region{1, 9, 9}, {-500, 0}, 20).Name(), "r0_0");  // a region without tiles
  EXPECT_FALSE(RegionFor(city, Region(), {170, 50}, 20).enabled());         // no regions: none
}

TEST(TilesTest, TheIndexRoundTripsAndBadRecordsAreNamed) {
  const std::string dir = test::MakeTempDir("tiles_index");
  TileIndex index = FourTiles();
  Geodetic origin;
  origin.latitude = 1.2995 * M_PI / 180;
  origin.longitude = 103.7872 * M_PI / 180;
  origin.altitude = 15;
  index.geodetic_origin = origin;
  WriteTileIndex(dir + "/tiles.txt", index);
  const TileIndex back = ReadTileIndex(dir + "/tiles.txt");
  EXPECT_EQ(back.tile_size, 100);
  EXPECT_EQ(back.margin, 60);
  ASSERT_TRUE(back.geodetic_origin);
  EXPECT_EQ(FormatGeodeticOrigin(*back.geodetic_origin), FormatGeodeticOrigin(origin));
  ASSERT_EQ(back.tiles.size(), 4u);
  EXPECT_EQ(back.tiles[3].file, "tile_x0_y0.rlm");
  EXPECT_EQ(back.tiles[3].crc32, 0xabcdef01u);

  const std::string good = ReadFileBytes(dir + "/tiles.txt");
  auto expect_refused = [&](const std::string& text, const std::vector<std::string>& fragments) {
    WriteFileAtomically(dir + "/bad.txt", text);
    test::ExpectInputError([&] { ReadTileIndex(dir + "/bad.txt"); }, fragments);
  };
  expect_refused("", {"bad.txt", "empty"});
  expect_refused("tile_size 100\n", {"bad.txt:1", "rigloc-tiles 1"});
  expect_refused("rigloc-tiles 2\n", {"bad.txt:1", "version must be 1"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\n", {"lists no tiles"});
  expect_refused("rigloc-tiles 1\ntile_size 5\nmargin 1\ngeo_origin none\ntile 0 0 a.rlm 1 2 00000000\n",
                 {"tile size 5"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 300\ngeo_origin none\ntile 0 0 a.rlm 1 2 00000000\n",
                 {"margin 300"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin north\ntile 0 0 a.rlm 1 2 00000000\n",
                 {"bad.txt:4", "geo_origin 'north'"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\ntile 0 0 a.rlm 1 2\n",
                 {"bad.txt:5", "tile X Y FILE POINTS BYTES CRC32"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\ntile 0 0 ../a.rlm 1 2 00000000\n",
                 {"bad.txt:5", "must be a name in the index's directory"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\ntile 0 0 a.rlm 1 2 xyz\n",
                 {"bad.txt:5", "8 hex digits"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\ntile 0 0 a.rlm 1 2 00000000\n"
                 "tile 0 0 b.rlm 1 2 00000000\n",
                 {"x0_y0 is listed twice"});
  expect_refused("rigloc-tiles 1\ntile_size 100\nmargin 60\ngeo_origin none\ncolour blue\n", {"bad.txt:5", "unknown record 'colour'"});
  test::ExpectInputError([&] { ReadTileIndex(dir + "/none.txt"); }, {"none.txt", "cannot open"});
}

TEST(TilesTest, CuttingPutsPointsNearABorderInBothTiles) {
  ColmapModel model;
  model.images[1].image_id = 1;
  model.images[1].name = "a.png";
  uint64_t id = 1;
  // 1200 points spread over each of two squares of 100 m, one 5 m from their border.
  for (int square : {0, 1})
    for (int i = 0; i < 1200; ++i) {
      ColmapPoint3D point;
      point.xyz = Eigen::Vector3d(square * 100 + 10 + (i % 40) * 2, 10 + (i / 40) * 2.5, 1);
      point.track = {{1, static_cast<uint32_t>(i)}};
      model.points3D[id++] = point;
    }
  ColmapPoint3D border;
  border.xyz = Eigen::Vector3d(95, 50, 1);
  border.track = {{1, 0}};
  model.points3D[id++] = border;
  const auto tiles = CutIntoTiles(model, 100, 10);
  ASSERT_EQ(tiles.size(), 2u);
  EXPECT_TRUE(tiles[0].second.points3D.count(id - 1));
  EXPECT_TRUE(tiles[1].second.points3D.count(id - 1));  // within 10 m of tile (1, 0)
  EXPECT_EQ(tiles[0].second.images.size(), 1u);
  EXPECT_TRUE(tiles[0].second.images.at(1).points2D.empty());
  size_t uncovered = 7;
  const auto no_margin = CutIntoTiles(model, 100, 0, kMinTilePoints, &uncovered);
  EXPECT_EQ(no_margin[0].second.points3D.size() + no_margin[1].second.points3D.size(), model.points3D.size());
  EXPECT_EQ(uncovered, 0u);
  // A square with too few points is no tile; its points beyond every margin are counted.
  test::ExpectInputError([&] { CutIntoTiles(model, 100, 0, 5000); }, {"no square holds 5000 points"});
  test::ExpectInputError([&] { CutIntoTiles(model, 100, 200); }, {"margin 200"});
  model.points3D[id++].xyz = Eigen::Vector3d(900, 900, 0);
  model.points3D[id - 1].track = {{1, 0}};
  CutIntoTiles(model, 100, 10, kMinTilePoints, &uncovered);
  EXPECT_EQ(uncovered, 1u);
}

// The small city: 2 x 2 blocks of 80 m centred on the origin, so tiles of 100 m meet at its
// central intersection.
struct SmallCity {
  std::string dir, untiled, tiles;
  SimWorld world;
};

const SmallCity& GetSmallCity() {
  static const SmallCity* city = [] {
    auto* c = new SmallCity;
    c->dir = test::MakeTempDir("tiles_city");
    SimOptions options;
    options.city_blocks_x = 2;
    options.city_blocks_y = 2;
    options.city_block_size = 80;
    options.facade_density = 0.4;
    options.map_frame_spacing = 2;
    options.query_frame_spacing = 10;
    options.conditions = {"sunny"};
    c->world = SimulateWorld(options);
    WriteWorld(c->world, c->dir + "/world", false);
    MapBuilderOptions builder;
    builder.num_words = 256;  // a coarser vocabulary than a map of this size gets: the test's time
    builder.kmeans_iterations = 8;
    builder.max_training_descriptors = 30000;
    Map untiled = BuildMap(c->dir + "/world/map/sparse", c->dir + "/world/map/database.db", builder);
    c->untiled = c->dir + "/untiled.rlm";
    WriteMapFile(c->untiled, untiled);
    c->tiles = c->dir + "/tiles";
    BuildTiledMap(c->dir + "/world/map/sparse", c->dir + "/world/map/database.db", builder, 100, 60, c->tiles);
    return c;
  }();
  return *city;
}

TEST(TilesTest, ATraversalAcrossTileBordersLocalizesAsWellAsUntiled) {
  const SmallCity& city = GetSmallCity();
  LocalizerOptions options;
  const TiledLocalizer tiles(city.tiles, options, 2);
  ASSERT_EQ(tiles.num_tiles(), 4u);
  Map untiled_map = ReadMapFile(city.untiled);
  const Localizer untiled(untiled_map, options);
  const QuerySet& query = city.world.queries[0];
  size_t localized_tiled = 0, localized_untiled = 0, crossings = 0, searched = 0;
  std::set<std::string> tiles_used;
  for (size_t i = 0; i < query.traversal.frames.size(); ++i) {
    const RigFrame& frame = query.traversal.frames[i];
    const PosePrior prior = PriorFromGps(query.traversal.gps[i]);
    const TiledResult tiled = tiles.Localize(query.traversal.rig, frame, LocalizationMode::kRig, &prior);
    const LocalizationResult plain = untiled.Localize(query.traversal.rig, frame, LocalizationMode::kRig, &prior);
    const Eigen::Vector3d truth = query.ground_truth[i].world_from_rig.translation;
    EXPECT_TRUE(tiled.by_prior);
    searched += tiled.searched.size();
    if (tiled.result.success() && (tiled.result.world_from_rig().translation - truth).norm() < 0.5) {
      ++localized_tiled;
      tiles_used.insert(tiles.index().tiles[tiled.tile].id.Name());
    }
    if (plain.success() && (plain.world_from_rig().translation - truth).norm() < 0.5) ++localized_untiled;
    if (i > 0) {
      const TileIndex& index = tiles.index();
      crossings += !(index.TileAt(truth.head<2>()) ==
                     index.TileAt(query.ground_truth[i - 1].world_from_rig.translation.head<2>()));
    }
  }
  const size_t n = query.traversal.frames.size();
  std::printf("localized %zu tiled, %zu untiled of %zu frames; %zu border crossings, %zu tiles used, %.2f searched per frame\n", localized_tiled, localized_untiled, n, crossings, tiles_used.size(), static_cast<double>(searched) / n);
  EXPECT_GE(crossings, 2u) << "the traversal should cross tile borders";
  EXPECT_GE(tiles_used.size(), 3u);
  EXPECT_GE(localized_tiled + n / 20, localized_untiled) << localized_tiled << " vs " << localized_untiled;
  EXPECT_GE(localized_tiled, n * 9 / 10);
  EXPECT_LT(searched, 3 * n);  // the 50 m prior bound reaches 1-4 tiles
  // Without a prior every tile is a candidate (in index order, stopping at a pose in its tile).
  const TiledResult blind = tiles.Localize(query.traversal.rig, query.traversal.frames[0], LocalizationMode::kRig);
  EXPECT_FALSE(blind.by_prior);
  EXPECT_GE(blind.searched.size(), 1u);
  EXPECT_TRUE(blind.result.success());
  // A prior outside the city finds no tile, and says so.
  PosePrior away;
  away.position_in_world = Eigen::Vector3d(5000, 0, 0);
  const TiledResult outside = tiles.Localize(query.traversal.rig, query.traversal.frames[0], LocalizationMode::kRig, &away);
  EXPECT_FALSE(outside.result.success());
  EXPECT_TRUE(outside.searched.empty());
  EXPECT_NE(outside.result.reason.find("outside every tile"), std::string::npos) << outside.result.reason;
}

// The tiles read after the start (in the background, or each when a frame first needs it) give
// the poses of the tiles read at start, share one vocabulary, and are read once even when
// several frames need the same tile at once.
TEST(TilesTest, TilesReadAfterTheStartGiveThePosesOfTilesReadAtStart) {
  const SmallCity& city = GetSmallCity();
  LocalizerOptions options;
  const TiledLocalizer at_start(city.tiles, options, 2);
  const TiledLocalizer on_demand(city.tiles, options, 2, {}, TileLoading::kOnDemand);
  EXPECT_EQ(at_start.num_loaded(), at_start.num_tiles());
  EXPECT_EQ(on_demand.num_loaded(), 0u);
  EXPECT_EQ(on_demand.loaded_map(0), nullptr);
  EXPECT_EQ(on_demand.num_points(), at_start.num_points());  // from the index
  // One vocabulary for the city: built into every tile, held once after the read.
  for (size_t i = 0; i < at_start.num_tiles(); ++i) {
    EXPECT_TRUE(at_start.loaded_map(i)->vocabulary.SharesWith(at_start.loaded_map(0)->vocabulary)) << i;
    EXPECT_EQ(at_start.loaded_map(i)->metadata.at("build.num_words_rule"), "shared by the city's tiles");
  }
  const QuerySet& query = city.world.queries[0];
  // Frames from every part of the traversal, four threads at once on the tiles not yet read.
  const size_t n = query.traversal.frames.size();
  std::vector<TiledResult> lazy(n);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (size_t i = t; i < n; i += 4) {
        const PosePrior prior = PriorFromGps(query.traversal.gps[i]);
        lazy[i] = on_demand.Localize(query.traversal.rig, query.traversal.frames[i], LocalizationMode::kRig, &prior);
      }
    });
  for (auto& thread : threads) thread.join();
  size_t waited = 0, same = 0;
  for (size_t i = 0; i < n; ++i) {
    const PosePrior prior = PriorFromGps(query.traversal.gps[i]);
    const TiledResult eager = at_start.Localize(query.traversal.rig, query.traversal.frames[i], LocalizationMode::kRig, &prior);
    waited += lazy[i].read_ms > 0;
    EXPECT_EQ(eager.result.success(), lazy[i].result.success()) << i;
    EXPECT_EQ(eager.tile, lazy[i].tile) << i;
    if (eager.result.success() && lazy[i].result.success() &&
        (eager.result.world_from_rig().translation - lazy[i].result.world_from_rig().translation).norm() < 1e-9)
      ++same;
  }
  EXPECT_EQ(on_demand.num_loaded(), on_demand.num_tiles());  // the traversal reaches every tile
  EXPECT_GE(waited, 1u);
  EXPECT_LE(waited, n / 4);  // the frames that came first to a tile
  EXPECT_GE(same + n / 20, n) << same << " of " << n << " frames with the same pose";
  EXPECT_TRUE(on_demand.tile_errors().empty());
  for (size_t i = 0; i < on_demand.num_tiles(); ++i)
    EXPECT_TRUE(on_demand.loaded_map(i)->vocabulary.SharesWith(on_demand.loaded_map(0)->vocabulary)) << i;
  // A frame cancelled before its tile is read reads none.
  {
    const TiledLocalizer untouched(city.tiles, options, 2, {}, TileLoading::kOnDemand);
    const std::function<bool()> cancelled = [] { return true; };
    const TiledResult result = untouched.Localize(query.traversal.rig, query.traversal.frames[0],
                                                  LocalizationMode::kRig, nullptr, &cancelled);
    EXPECT_FALSE(result.result.success());
    EXPECT_EQ(untouched.num_loaded(), 0u);
  }
  // In the background: every tile read without a frame asking.
  const TiledLocalizer background(city.tiles, options, 2, {}, TileLoading::kInBackground);
  EXPECT_TRUE(background.LoadAll());
  EXPECT_EQ(background.num_loaded(), background.num_tiles());
  EXPECT_EQ(ParseTileLoading("demand", "x"), TileLoading::kOnDemand);
  test::ExpectInputError([] { ParseTileLoading("lazy", "flag --tile-loading"); },
                         {"flag --tile-loading", "'lazy'", "start, background or demand"});
}

TEST(TilesTest, AMissingTruncatedOrForeignTileIsRefusedAtLoad) {
  const SmallCity& city = GetSmallCity();
  const LocalizerOptions options;
  auto copy = [&](const std::string& tag) {
    const std::string dir = test::MakeTempDir(tag);
    for (const auto& entry : fs::directory_iterator(city.tiles)) fs::copy(entry.path(), dir + "/" + entry.path().filename().string());
    return dir;
  };
  const TileIndex index = ReadTileIndex(city.tiles + "/tiles.txt");
  const std::string victim = index.tiles[1].file;
  // Every way of reading tiles checks these at start.
  const TileLoading kAll[] = {TileLoading::kAtStart, TileLoading::kInBackground, TileLoading::kOnDemand};
  {
    const std::string dir = copy("tiles_missing");
    fs::remove(dir + "/" + victim);
    for (TileLoading loading : kAll)
      test::ExpectInputError([&] { TiledLocalizer(dir, options, 1, {}, loading); }, {victim, "is missing"});
  }
  {
    const std::string dir = copy("tiles_truncated");
    const std::string bytes = ReadFileBytes(dir + "/" + victim);
    WriteFileAtomically(dir + "/" + victim, bytes.substr(0, bytes.size() / 2));
    for (TileLoading loading : kAll)
      test::ExpectInputError([&] { TiledLocalizer(dir, options, 1, {}, loading); }, {victim, "truncated"});
  }
  {
    // Another city's tile: the same map with another geodetic origin, the index updated to it.
    const std::string dir = copy("tiles_foreign");
    Map map = ReadMapFile(dir + "/" + victim);
    map.metadata["geo.origin"] = "47.376900000 8.541700000 408.000";
    const std::string bytes = SerializeMap(map);
    WriteFileAtomically(dir + "/" + victim, bytes);
    TileIndex changed = index;
    changed.tiles[1].bytes = bytes.size();
    changed.tiles[1].crc32 = Crc32(0, bytes.data(), bytes.size());
    WriteTileIndex(dir + "/tiles.txt", changed);
    for (TileLoading loading : kAll)
      test::ExpectInputError([&] { TiledLocalizer(dir, options, 1, {}, loading); },
                             {victim, "another frame", "another city"});
  }
  {
    // A tile changed after the index was written (same size, other bytes).
    const std::string dir = copy("tiles_changed");
    std::string bytes = ReadFileBytes(dir + "/" + victim);
    bytes[bytes.size() / 2] ^= 0x5a;
    WriteFileAtomically(dir + "/" + victim, bytes);
    test::ExpectInputError([&] { TiledLocalizer(dir, options, 1); }, {victim, "CRC-32"});
    // Read after the start, it is found at its read: named, not matched against, the others served.
    const TiledLocalizer lazy(dir, options, 1, {}, TileLoading::kOnDemand);
    EXPECT_FALSE(lazy.Load(1));
    EXPECT_FALSE(lazy.Load(1));  // not read again
    EXPECT_TRUE(lazy.Load(0));
    EXPECT_FALSE(lazy.LoadAll());
    ASSERT_EQ(lazy.tile_errors().size(), 1u);
    EXPECT_NE(lazy.tile_errors()[0].find("tile " + index.tiles[1].id.Name() + ": "), std::string::npos);
    EXPECT_NE(lazy.tile_errors()[0].find("CRC-32"), std::string::npos) << lazy.tile_errors()[0];
    EXPECT_EQ(lazy.loaded_map(1), nullptr);
    const SmallCity& small = GetSmallCity();
    const QuerySet& query = small.world.queries[0];
    const TiledResult result = lazy.Localize(query.traversal.rig, query.traversal.frames[0], LocalizationMode::kRig);
    for (const TileId& id : result.searched) EXPECT_FALSE(id == index.tiles[1].id);
  }
  {
    // Two tiles swapped: each is another tile than the index says.
    const std::string dir = copy("tiles_swapped");
    TileIndex swapped = index;
    std::swap(swapped.tiles[0].file, swapped.tiles[1].file);
    std::swap(swapped.tiles[0].bytes, swapped.tiles[1].bytes);
    std::swap(swapped.tiles[0].crc32, swapped.tiles[1].crc32);
    std::swap(swapped.tiles[0].num_points, swapped.tiles[1].num_points);
    WriteTileIndex(dir + "/tiles.txt", swapped);
    for (TileLoading loading : kAll)
      test::ExpectInputError([&] { TiledLocalizer(dir, options, 1, {}, loading); }, {"the index lists it as tile"});
  }
}

}  // namespace
}  // namespace rigloc

// rigloc: the offline tool.
//   sim        generate a synthetic driving world (map model + database, query traversals)
//   map build  build a localization map from a COLMAP model and its database.db
//   map info   describe a map file
//   localize   localize a query traversal offline (no server), writing poses and statistics
//   eval       evaluate estimated poses against ground truth (table, CSV, plot)
#include <spdlog/spdlog.h>
#include <sys/resource.h>

#include <cstdio>
#include <cmath>
#include <algorithm>
#include <filesystem>
#include <optional>
#include <fstream>
#include <iostream>
#include <sstream>

#include "core/util/allocator.h"
#include "core/util/timer.h"
#include "core/eval/calibration.h"
#include "core/eval/evaluation.h"
#include "core/eval/plot.h"
#include "core/eval/trajectory.h"
#include "core/mapping/colmap_cli.h"
#include "core/localizer/localizer.h"
#include "core/localizer/tiled_localizer.h"
#include "core/io/binary_io.h"
#include "core/io/colmap_database.h"
#include "core/map/map_index.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/sim/world.h"
#include "core/util/error.h"
#include "core/localizer/localizer_flags.h"
#include "core/util/commands.h"
#include "core/util/flags.h"
#include "server/credentials.h"
#include "core/util/progress.h"
#include "core/util/logging.h"

namespace rigloc {
namespace {

std::vector<std::string> SplitComma(const std::string& text) {
  std::vector<std::string> parts;
  std::stringstream stream(text);
  std::string part;
  while (std::getline(stream, part, ','))
    if (!part.empty()) parts.push_back(part);
  return parts;
}

int Sim(const std::vector<std::string>& args) {
  Flags flags("rigloc sim --out DIR [flags]\nGenerates a seeded synthetic world into DIR.");
  SimOptions defaults;
  flags.AddRequired("out", "output folder");
  flags.AddInt("seed", static_cast<long long>(defaults.seed), "random seed");
  flags.AddDouble("length", defaults.loop_length, "road loop length, metres");
  flags.AddString("city", "",
                  "NXxNY: a city of NX x NY blocks (even counts) instead of the loop, e.g. 8x8 "
                  "(docs/SIMULATION.md, \"City\")");
  flags.AddDouble("block-size", defaults.city_block_size, "city block size, metres (street to street)");
  flags.AddDouble("query-length", defaults.query_length,
                  "metres each query traversal drives from its random start (0: the whole loop or route)");
  flags.AddString("camera-model", defaults.camera_model, "PINHOLE or OPENCV_FISHEYE");
  flags.AddDouble("focal", defaults.focal_length, "focal length, pixels");
  flags.AddString("rig-layout", defaults.rig_layout, "front-left-rear-right, left-rear-right or car6");
  flags.AddDouble("map-spacing", defaults.map_frame_spacing, "metres between mapping frames");
  flags.AddInt("width", defaults.image_width, "image width, pixels");
  flags.AddInt("height", defaults.image_height, "image height, pixels");
  flags.AddDouble("facade-density", defaults.facade_density, "points per m^2 of facade");
  flags.AddInt("features-per-camera", defaults.max_features_per_camera, "maximum query features per camera");
  flags.AddDouble("query-spacing", defaults.query_frame_spacing, "metres between query frames");
  flags.AddString("conditions", "sunny,overcast", "comma-separated query conditions (sunny, overcast, night, dusk; NAME-K: the K-th traversal under NAME)");
  flags.AddBool("text-model", false, "write the COLMAP model as text instead of binary");
  flags.AddInt("threads", defaults.num_threads, "worker threads");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  SimOptions options;
  options.seed = static_cast<uint64_t>(flags.GetInt("seed"));
  options.loop_length = flags.GetDouble("length");
  options.camera_model = flags.GetString("camera-model");
  options.focal_length = flags.GetDouble("focal");
  options.rig_layout = flags.GetString("rig-layout");
  options.map_frame_spacing = flags.GetDouble("map-spacing");
  options.image_width = static_cast<int>(flags.GetInt("width"));
  options.image_height = static_cast<int>(flags.GetInt("height"));
  options.facade_density = flags.GetDouble("facade-density");
  options.query_frame_spacing = flags.GetDouble("query-spacing");
  options.conditions = SplitComma(flags.GetString("conditions"));
  options.num_threads = static_cast<int>(flags.GetInt("threads"));
  options.city_block_size = flags.GetDouble("block-size");
  options.query_length = flags.GetDouble("query-length");
  if (const std::string city = flags.GetString("city"); !city.empty()) {
    int nx = 0, ny = 0;
    char end = 0;
    RIGLOC_CHECK_INPUT(std::sscanf(city.c_str(), "%dx%d%c", &nx, &ny, &end) == 2,
                       "flag --city '", city, "' is not NXxNY (e.g. 8x8)");
    options.city_blocks_x = nx;
    options.city_blocks_y = ny;
  }
  RIGLOC_CHECK_INPUT(!options.conditions.empty(), "flag --conditions is empty");
  RIGLOC_CHECK_INPUT(flags.GetInt("features-per-camera") >= 1,
                     "flag --features-per-camera must be >= 1");
  options.max_features_per_camera = static_cast<int>(flags.GetInt("features-per-camera"));
  options.Check();
  // Fail before the simulation, not after it, if the output folder cannot be made.
  const std::string map_folder = flags.GetString("out") + "/map";
  std::filesystem::create_directories(map_folder);
  // The mapping images' features go straight into the database as they are simulated, so that a
  // city's are never all held (rigloc-scale-bench measures the peak).
  ColmapDatabase database = ColmapDatabase::Create(map_folder + "/database.db");
  std::vector<uint32_t> camera_ids;
  for (const RigCamera& camera : MakeRig(options).cameras) camera_ids.push_back(database.WriteCamera(camera.camera));
  database.BeginTransaction();
  const SimWorld world = SimulateWorld(options, [&](const std::string& name, size_t camera, const FeatureSet& features) {
    database.WriteFeatures(database.WriteImage(name, camera_ids[camera]), features);
  });
  database.Commit();
  WriteWorld(world, flags.GetString("out"), flags.GetBool("text-model"), /*write_database=*/false);
  std::printf("world written to %s: %zu points, %zu mapping images, %zu map points\n",
              flags.GetString("out").c_str(), world.points.size(), world.model.images.size(),
              world.model.points3D.size());
  return 0;
}

// The map builder's flags, shared by 'map build' and 'map colmap'.
void AddBuilderFlags(Flags* flags) {
  MapBuilderOptions defaults;
  flags->AddInt("words", defaults.num_words,
                 "vocabulary size; 0: sized to the map, a word per 8 points (nearest power of two)");
  flags->AddInt("pq-subspaces", defaults.pq_subspaces, "PQ sub-spaces (code bytes per entry)");
  flags->AddInt("descriptors-per-point", defaults.max_descriptors_per_point,
                "track descriptors used per point");
  flags->AddString("assignment", "two-level16",
                   "word assignment: two-level16 (integer kernel), two-level (float) or flann");
  flags->AddInt("coarse-candidates", defaults.coarse_candidates, "two-level: coarse cells searched");
  flags->AddInt("flann-checks", defaults.flann_checks, "flann: leaves checked per word assignment");
  flags->AddInt("seed", static_cast<long long>(defaults.seed), "random seed");
  flags->AddInt("threads", defaults.num_threads, "worker threads");
  flags->AddInt("stored-neighbors", defaults.stored_neighbors,
                "co-visible neighbours per point stored in the map so that loading it does not "
                "search them (the localizer uses 200; 0: not stored)");
  flags->AddString("geo-origin", "",
                   "LAT,LON,ALT (degrees, metres): geodetic origin of the model frame (ENU), or a "
                   "file holding 'LAT LON ALT' (rigloc sim writes map/geo_origin.txt)");
}

MapBuilderOptions BuilderOptionsFromFlags(const Flags& flags) {
  MapBuilderOptions options;
  if (!flags.GetString("geo-origin").empty()) {
    std::string text = flags.GetString("geo-origin");
    if (std::filesystem::is_regular_file(text)) {
      std::ifstream file(text);
      std::getline(file, text);
    }
    for (char& c : text)
      if (c == ',') c = ' ';
    std::istringstream stream(text);
    double latitude, longitude, altitude;
    RIGLOC_CHECK_INPUT(static_cast<bool>(stream >> latitude >> longitude >> altitude) &&
                           std::abs(latitude) <= 90 && std::abs(longitude) <= 180,
                       "flag --geo-origin: '", flags.GetString("geo-origin"),
                       "' is not LAT,LON,ALT in range (or a file holding them)");
    options.geodetic_origin = Geodetic{latitude * M_PI / 180, longitude * M_PI / 180, altitude};
  }
  options.num_words = static_cast<int>(flags.GetInt("words"));
  options.pq_subspaces = static_cast<int>(flags.GetInt("pq-subspaces"));
  options.max_descriptors_per_point = static_cast<int>(flags.GetInt("descriptors-per-point"));
  options.flann_checks = static_cast<int>(flags.GetInt("flann-checks"));
  options.coarse_candidates = static_cast<int>(flags.GetInt("coarse-candidates"));
  const std::string assignment = flags.GetString("assignment");
  RIGLOC_CHECK_INPUT(assignment == "two-level16" || assignment == "two-level" || assignment == "flann",
                     "flag --assignment: '", assignment, "' is not two-level16, two-level or flann");
  options.assignment = assignment == "flann"       ? WordAssignment::kFlann
                       : assignment == "two-level" ? WordAssignment::kTwoLevel
                                                   : WordAssignment::kTwoLevelInt16;
  options.seed = static_cast<uint64_t>(flags.GetInt("seed"));
  options.num_threads = static_cast<int>(flags.GetInt("threads"));
  RIGLOC_CHECK_INPUT(flags.GetInt("stored-neighbors") >= 0 && flags.GetInt("stored-neighbors") <= 100000,
                     "flag --stored-neighbors: ", flags.GetInt("stored-neighbors"),
                     " is out of range (0 to 100000)");
  options.stored_neighbors = static_cast<int>(flags.GetInt("stored-neighbors"));
  return options;
}

void WriteMapAndReport(const Map& map, const std::string& path) {
  WriteMapFile(path, map);
  std::printf("map written to %s\n%s", path.c_str(),
              FormatMapStats(ComputeMapStats(map), map).c_str());
}

int MapBuild(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc map build --model DIR --database FILE --out FILE [flags]\n"
      "Builds a localization map from a COLMAP sparse model and its feature database; with "
      "--tile-size, a directory of tiles (docs/FORMATS.md, \"Tile directory\").");
  flags.AddRequired("model", "COLMAP sparse model folder (cameras/images/points3D .bin or .txt)");
  flags.AddRequired("database", "COLMAP database.db with keypoints and descriptors");
  flags.AddRequired("out", "map file to write (.rlm); with --tile-size, the tile directory");
  flags.AddDouble("tile-size", 0, "metres: cut the map into square tiles of this size (0: one map file)");
  flags.AddDouble("tile-margin", 60,
                  "with --tile-size: metres a tile's points reach beyond its square (at least the "
                  "distance a camera sees, so that a rig in the square needs no other tile)");
  flags.AddString("tile-codebooks", "shared",
                  "with --tile-size: shared (one vocabulary and product quantizer trained for the "
                  "whole model) or own (each tile trains its own: 3-4x the build time)");
  AddBuilderFlags(&flags);
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  MapBuilderOptions options = BuilderOptionsFromFlags(flags);
  const std::string codebooks = flags.GetString("tile-codebooks");
  RIGLOC_CHECK_INPUT(codebooks == "shared" || codebooks == "own", "flag --tile-codebooks: '", codebooks,
                     "' is neither shared nor own");
  options.shared_tile_codebooks = codebooks == "shared";
  if (flags.GetDouble("tile-size") != 0) {
    const TileIndex index = BuildTiledMap(flags.GetString("model"), flags.GetString("database"), options,
                                          flags.GetDouble("tile-size"), flags.GetDouble("tile-margin"),
                                          flags.GetString("out"));
    uint64_t points = 0, bytes = 0;
    for (const TileEntry& tile : index.tiles) {
      std::printf("tile %-12s %10llu points %12llu bytes  %s\n", tile.id.Name().c_str(),
                  static_cast<unsigned long long>(tile.num_points), static_cast<unsigned long long>(tile.bytes),
                  tile.file.c_str());
      points += tile.num_points;
      bytes += tile.bytes;
    }
    std::printf("%zu tiles of %.0f m (margin %.0f m) in %s: %llu points (margins counted per tile), %.1f MB\n",
                index.tiles.size(), index.tile_size, index.margin, flags.GetString("out").c_str(),
                static_cast<unsigned long long>(points), bytes / 1e6);
    return 0;
  }
  WriteMapAndReport(BuildMap(flags.GetString("model"), flags.GetString("database"), options),
                    flags.GetString("out"));
  return 0;
}

// Names listed one per line (blank lines and '#' comments skipped).
std::vector<std::string> ReadNameList(const std::string& path) {
  std::ifstream file(path);
  RIGLOC_CHECK_INPUT(file.good(), path, ": cannot open");
  std::vector<std::string> names;
  std::string line;
  while (std::getline(file, line)) {
    const size_t start = line.find_first_not_of(" \t\r");
    if (start == std::string::npos || line[start] == '#') continue;
    names.push_back(line.substr(start, line.find_last_not_of(" \t\r") - start + 1));
  }
  return names;
}

ColmapModel RestrictToImages(const ColmapModel& model, const std::vector<std::string>& names,
                             const std::string& what) {
  ColmapModel out;
  out.cameras = model.cameras;
  for (const std::string& name : names) {
    auto it = std::find_if(model.images.begin(), model.images.end(),
                           [&](const auto& entry) { return entry.second.name == name; });
    RIGLOC_CHECK_INPUT(it != model.images.end(), what, ": image '", name, "' is not in the model");
    out.images.insert(*it);
  }
  return out;
}

void AddColmapFlags(Flags* flags) {
  ColmapCliOptions defaults;
  flags->AddString("colmap", defaults.executable, "COLMAP executable");
  flags->AddInt("max-image-size", defaults.max_image_size, "SIFT: images are downscaled to this size");
  flags->AddInt("max-features", defaults.max_num_features, "SIFT: features per image");
  flags->AddInt("nearby-images", defaults.nearby_images, "images matched with each image");
  flags->AddInt("colmap-threads", defaults.num_threads, "COLMAP threads");
}

ColmapCliOptions ColmapOptionsFromFlags(const Flags& flags) {
  ColmapCliOptions options;
  options.executable = flags.GetString("colmap");
  options.max_image_size = static_cast<int>(flags.GetInt("max-image-size"));
  options.max_num_features = static_cast<int>(flags.GetInt("max-features"));
  options.nearby_images = static_cast<int>(flags.GetInt("nearby-images"));
  options.num_threads = static_cast<int>(flags.GetInt("colmap-threads"));
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "COLMAP flags: ", error);
  return options;
}

int MapColmap(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc map colmap --model DIR --images DIR --work DIR --out FILE [--image-list FILE] [flags]\n"
      "Maps images with known poses with COLMAP 3.8 (SIFT, matching of nearby images,\n"
      "point_triangulator, bundle adjustment with the poses held) and builds the map; then\n"
      "reports how well the known poses agree with the images (--pose-agreement).");
  flags.AddRequired("model", "COLMAP model with the known poses (cam_from_world); points are ignored");
  flags.AddRequired("images", "folder of the model's images");
  flags.AddRequired("work", "folder for COLMAP's database, logs and models");
  flags.AddRequired("out", "map file to write (.rlm)");
  flags.AddString("image-list", "", "map only these images (names, one per line)");
  flags.AddBool("pose-agreement", true,
                "after the map, a bundle adjustment with the poses free, to report how well the "
                "known poses agree with the images (a full adjustment: false skips it on large maps)");
  AddBuilderFlags(&flags);
  AddColmapFlags(&flags);
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const MapBuilderOptions builder = BuilderOptionsFromFlags(flags);
  const ColmapCliOptions colmap = ColmapOptionsFromFlags(flags);
  ColmapModel model = ReadColmapModel(flags.GetString("model"));
  if (!flags.GetString("image-list").empty())
    model = RestrictToImages(model, ReadNameList(flags.GetString("image-list")),
                             flags.GetString("image-list"));
  const KnownPoseMapping mapping =
      MapWithKnownPoses(colmap, model, flags.GetString("images"), flags.GetString("work"));
  std::printf("COLMAP: %zu points from %zu images (features %.1f s, matching %.1f s, "
              "triangulation and BA %.1f s); model in %s\n",
              mapping.num_points, model.images.size(), mapping.seconds_features,
              mapping.seconds_matching, mapping.seconds_triangulation, mapping.sparse_dir.c_str());
  if (flags.GetBool("pose-agreement") && model.images.size() >= 4) {
    // How well the given poses agree with the images: a floor under every localization's error
    // against them (core/mapping/pose_agreement.h).
    // A report, not a condition of the map: when it cannot be measured (COLMAP fails, the
    // centres lie on a line), the map is still built and the reason is printed.
    try {
      double seconds = 0;
      const PoseAgreement agreement =
          MeasurePoseAgreement(colmap, mapping.sparse_dir, model, flags.GetString("work"), &seconds);
      std::printf("known poses against a bundle adjustment free to move them (%.1f s): %.2f mm and "
                  "%.4f deg per axis (median centre %.2f mm, max %.2f mm)\n",
                  seconds, 1e3 * agreement.sigma_position_m, agreement.sigma_rotation_rad * 180 / M_PI,
                  1e3 * agreement.median_position_m, 1e3 * agreement.max_position_m);
    } catch (const InputError& error) {
      std::printf("known poses' agreement with the images not measured: %s\n", error.what());
    }
  }
  WriteMapAndReport(BuildMap(mapping.sparse_dir, mapping.database_path, builder),
                    flags.GetString("out"));
  return 0;
}

// Query frames from real images: features from COLMAP's extractor (as the map's), one frame per
// line of --frames, one image per rig camera.
int QueryColmap(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc query colmap --images DIR --rig FILE --frames FILE --out DIR [flags]\n"
      "Extracts the features of query images with COLMAP and writes a query traversal.");
  flags.AddRequired("images", "folder of the query images");
  flags.AddRequired("rig", "rig calibration (rig.txt format: cameras with cam_from_rig)");
  flags.AddRequired("frames", "one frame per line: TIMESTAMP IMAGE_OF_CAMERA_0 IMAGE_OF_CAMERA_1 ...");
  flags.AddRequired("out", "traversal folder to write (rig.txt, frames.bin[, groundtruth.txt])");
  flags.AddString("database", "", "COLMAP database for the query features (default OUT/query.db; "
                  "images already in it are not extracted again)");
  flags.AddString("groundtruth-model", "",
                  "COLMAP model with the query images' true poses: writes groundtruth.txt");
  AddColmapFlags(&flags);
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const ColmapCliOptions colmap = ColmapOptionsFromFlags(flags);
  const RigCalibration rig = ReadRigCalibration(flags.GetString("rig"));
  const std::string out = flags.GetString("out");
  std::filesystem::create_directories(out);
  // A traversal of an earlier run would look usable if this one failed: it goes first, and the
  // new one is written only once everything it needs has been read and checked.
  for (const char* file : {"rig.txt", "frames.bin", "groundtruth.txt"})
    std::filesystem::remove(std::filesystem::path(out) / file);
  const std::string database =
      flags.GetString("database").empty() ? out + "/query.db" : flags.GetString("database");
  std::vector<std::pair<double, std::vector<std::string>>> frames;
  {
    std::ifstream file(flags.GetString("frames"));
    RIGLOC_CHECK_INPUT(file.good(), flags.GetString("frames"), ": cannot open");
    std::string line;
    for (int number = 1; std::getline(file, line); ++number) {
      if (line.find_first_not_of(" \t\r") == std::string::npos || line[0] == '#') continue;
      std::istringstream stream(line);
      double timestamp;
      std::vector<std::string> names;
      std::string name;
      RIGLOC_CHECK_INPUT(static_cast<bool>(stream >> timestamp), flags.GetString("frames"), ":",
                         number, ": expected TIMESTAMP IMAGE...");
      while (stream >> name) names.push_back(name);
      RIGLOC_CHECK_INPUT(names.size() == rig.cameras.size(), flags.GetString("frames"), ":", number,
                         ": ", names.size(), " images for a rig of ", rig.cameras.size(), " cameras");
      for (const auto& [earlier, unused] : frames)
        RIGLOC_CHECK_INPUT(std::abs(earlier - timestamp) > 1e-3, flags.GetString("frames"), ":",
                           number, ": timestamp ", std::to_string(timestamp),
                           " repeats an earlier frame's (within 1 ms): timestamps must be distinct");
      frames.push_back({timestamp, names});
    }
  }
  RIGLOC_CHECK_INPUT(!frames.empty(), flags.GetString("frames"), ": no frames");
  std::vector<std::pair<std::string, Camera>> images;
  for (const auto& [timestamp, names] : frames)
    for (size_t c = 0; c < names.size(); ++c) images.push_back({names[c], rig.cameras[c].camera});
  ExtractFeatures(colmap, database, flags.GetString("images"), images, out + "/colmap");
  const std::vector<RigFrame> rig_frames = FramesFromDatabase(database, frames, &rig);
  std::vector<StampedPose> poses;
  if (!flags.GetString("groundtruth-model").empty()) {
    const ColmapModel truth = ReadColmapModel(flags.GetString("groundtruth-model"));
    for (const auto& frame : frames) {
      const double timestamp = frame.first;
      const std::vector<std::string>& names = frame.second;
      auto it = std::find_if(truth.images.begin(), truth.images.end(),
                             [&](const auto& entry) { return entry.second.name == names[0]; });
      RIGLOC_CHECK_INPUT(it != truth.images.end(), flags.GetString("groundtruth-model"),
                         ": has no image '", names[0], "'");
      // world_from_rig = world_from_cam0 * cam0_from_rig.
      poses.push_back({timestamp, it->second.cam_from_world.Inverse() * rig.cameras[0].cam_from_rig});
    }
  }
  // Each file is written atomically; frames.bin, which makes the folder a traversal, last.
  WriteRigCalibration(out + "/rig.txt", rig);
  if (!poses.empty()) WriteTumFile(out + "/groundtruth.txt", poses);
  WriteRigFrames(out + "/frames.bin", rig.cameras.size(), rig_frames);
  std::printf("wrote %zu frames of a %zu-camera rig to %s\n", rig_frames.size(),
              rig.cameras.size(), out.c_str());
  return 0;
}

int MapInfo(const std::vector<std::string>& args) {
  Flags flags("rigloc map info --map FILE\nDescribes a map file.");
  flags.AddRequired("map", "map file (.rlm)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const std::string path = flags.GetString("map");
  const std::string bytes = ReadFileBytes(path);
  const Map map = DeserializeMap(bytes, path);
  std::printf("map %s (format v%u)\n%s", path.c_str(), kMapFileVersion,
              FormatMapStats(ComputeMapStats(map), map).c_str());
  // Bytes per map point (issue 18): in the file per section, and what a server holds after the
  // load (the map without the stored lists, plus the index built from them).
  const double points = std::max<size_t>(1, map.num_points());
  for (const auto& [tag, size] : MapFileSections(bytes, path))
    std::printf("file          %s %llu bytes (%.1f per point)\n", tag.c_str(),
                static_cast<unsigned long long>(size), size / points);
  std::printf("file          total %zu bytes (%.1f per point)\n", bytes.size(), bytes.size() / points);
  const MapIndex index = BuildMapIndex(map, LocalizerOptions().num_neighbors, 2);
  std::printf("served        index %zu bytes (%.1f per point; co-visible neighbours %s)\n",
              index.MemoryBytes(), index.MemoryBytes() / points,
              index.neighbors_from_map ? "from the file" : "searched");
  return 0;
}

int Localize(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc localize --map FILE|--maps DIR --query DIR --out-poses FILE --out-stats FILE\n"
      "Localizes every frame of a query traversal in-process (the server's code path without "
      "gRPC).");
  flags.AddString("map", "", "map file (.rlm)");
  flags.AddString("maps", "",
                  "tile directory (rigloc map build --tile-size): each frame is matched against the "
                  "tiles its prior selects (--prior), or all tiles without one");
  flags.AddRequired("query", "query traversal folder");
  flags.AddRequired("out-poses", "TUM output of world_from_rig");
  flags.AddRequired("out-stats", "CSV output of per-frame statistics");
  flags.AddString("out-covariance", "",
                  "output of each localized pose's covariance (timestamp and 36 values, "
                  "docs/FORMATS.md), for rigloc eval --covariance");
  AddLocalizerFlags(&flags);
  flags.AddString("mode", "rig", "rig, exhaustive, active-search-gc or active-search-mono");
  flags.AddBool("parallel", false, "rig mode: pose estimation on its own thread");
  flags.AddString("prior", "", "GPS priors file (T X Y Z HEADING_DEG ...; e.g. the query's gps.txt), "
                  "one per frame, for candidate filtering");
  flags.AddDouble("prior-position-m", 50, "with --prior: position uncertainty d, metres");
  flags.AddDouble("prior-heading-deg", 10, "with --prior: heading uncertainty theta, degrees");
  flags.AddBool("verbose", false, "print why frames failed");
  flags.AddBool("warm-up", true,
                "localize a synthetic frame first, so that the first frame's runtime is a warm "
                "one's (without it, the statistics mark the first frame cold)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const LocalizationMode mode = ModeFromName(flags.GetString("mode"));
  RIGLOC_CHECK_INPUT(flags.GetString("map").empty() != flags.GetString("maps").empty(),
                     "give one of --map FILE and --maps DIR");
  RIGLOC_CHECK_INPUT(flags.GetString("maps").empty() ||
                         std::filesystem::exists(std::filesystem::path(flags.GetString("maps")) / kTileIndexName),
                     "flag --maps ", flags.GetString("maps"), ": no ", kTileIndexName,
                     " there, not a tile directory (docs/FORMATS.md, \"Tile directory\")");
  Map map;
  if (!flags.GetString("map").empty()) map = ReadMapFile(flags.GetString("map"));
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  LocalizerOptions options;
  ApplyLocalizerFlags(flags, &options);
  options.mode = mode;
  options.parallel = flags.GetBool("parallel");
  std::vector<GpsPrior> priors;
  PosePrior prior_bounds;
  if (!flags.GetString("prior").empty()) {
    prior_bounds.position_uncertainty = flags.GetDouble("prior-position-m");
    prior_bounds.heading_uncertainty = flags.GetDouble("prior-heading-deg") * M_PI / 180;
    prior_bounds.Check("flags --prior-position-m / --prior-heading-deg:");
    priors = ReadGpsPriors(flags.GetString("prior"));
    RIGLOC_CHECK_INPUT(priors.size() == traversal.frames.size(), flags.GetString("prior"), ": has ",
                       priors.size(), " priors for ", traversal.frames.size(), " frames");
  }
  std::unique_ptr<Localizer> localizer;
  std::unique_ptr<TiledLocalizer> tiles;
  if (!flags.GetString("maps").empty())
    tiles = std::make_unique<TiledLocalizer>(flags.GetString("maps"), options, 2);
  else
    localizer = std::make_unique<Localizer>(map, options,
                                            BuildIndexReleasingStoredNeighbors(&map, options.num_neighbors, 2));
  const bool warm = flags.GetBool("warm-up");
  if (warm) tiles ? tiles->WarmUp() : localizer->WarmUp();
  size_t tiles_searched = 0;
  std::vector<StampedPose> poses;
  std::vector<StampedCovariance> covariances;
  std::vector<FrameStats> stats;
  Progress progress("localizing", traversal.frames.size());
  for (size_t i = 0; i < traversal.frames.size(); ++i) {
    const auto& frame = traversal.frames[i];
    std::optional<PosePrior> prior;
    if (!priors.empty()) prior = PriorFromGps(priors[i], prior_bounds);
    LocalizationResult result;
    if (tiles) {
      TiledResult tiled = tiles->Localize(traversal.rig, frame, mode, prior ? &*prior : nullptr);
      tiles_searched += tiled.searched.size();
      result = std::move(tiled.result);
    } else {
      result = localizer->Localize(traversal.rig, frame, mode, prior ? &*prior : nullptr);
    }
    if (!result.success() && flags.GetBool("verbose"))
      std::fprintf(stderr, "frame t=%.3f: %s: %s\n", frame.timestamp,
                   StatusName(result.status).c_str(), result.reason.c_str());
    // A stated exposure timing (exposure_timing.txt): the pose at the frame's timestamp, as the
    // server returns it.
    if (frame.twist) MoveResultToFrameTimestamp(frame.exposure, *frame.twist, &result);
    if (result.success()) poses.push_back({frame.timestamp, result.world_from_rig()});
    if (result.success() && result.uncertainty.valid)
      covariances.push_back({frame.timestamp, result.uncertainty.covariance});
    stats.push_back({frame.timestamp, StatusName(result.status), result.stats.time_total_ms,
                     result.stats.num_features, result.stats.num_matches,
                     result.stats.num_inliers, JoinSemicolons(result.inliers_per_camera),
                     JoinSemicolons(result.calibration_suspects), !warm && i == 0, result.reason});
    if (!result.calibration_suspects.empty())
      std::fprintf(stderr, "frame t=%.3f: calibration suspect: %s\n", frame.timestamp, result.reason.c_str());
    progress.Update(i + 1);
  }
  progress.Done();
  WriteTumFile(flags.GetString("out-poses"), poses);
  WriteFrameStatsCsv(flags.GetString("out-stats"), stats);
  if (!flags.GetString("out-covariance").empty())
    WriteCovarianceFile(flags.GetString("out-covariance"), covariances);
  std::printf("localized %zu of %zu frames\n", poses.size(), traversal.frames.size());
  if (tiles)
    std::printf("tiles searched per frame: %.2f of %zu (%s)\n",
                static_cast<double>(tiles_searched) / std::max<size_t>(1, traversal.frames.size()),
                tiles->num_tiles(), priors.empty() ? "no prior: all tiles" : "selected by the prior");
  return 0;
}

constexpr const char* kCalibrationLegend =
    "uncertainty: true errors within the stated 68 % horizontal radius and heading bound "
    "(calibrated: 60-76 %), NEES mean (6) and median (5.35), the median stated radius, the NEES "
    "means of the rotation and the translation alone (3 each)\n";

int EvalFusion(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc eval fusion --groundtruth FILE --fused FILE [--localization FILE] [--vio FILE] "
      "[--out-dir DIR]\nATE (horizontal RMSE) and RPE of the fused, localization-only and "
      "VIO-only trajectories (the VIO integrated from the true start); plot of both.");
  flags.AddRequired("groundtruth", "TUM ground truth at camera rate (groundtruth_vio.txt)");
  flags.AddRequired("fused", "TUM fused poses (rigloc-client session: fused.tum)");
  flags.AddString("localization", "", "TUM localization-only poses (localization.tum)");
  flags.AddString("vio", "", "VIO motions (vio.txt) for the VIO-only trajectory");
  flags.AddString("covariance", "",
                  "the fused poses' covariances (rigloc-client session: fused_covariance.txt): "
                  "prints whether they are calibrated and, with --out-dir, plots it");
  flags.AddDouble("rpe-delta", 1.0, "time delta of the RPE, seconds");
  flags.AddString("name", "fusion", "name of the plot");
  flags.AddString("out-dir", "", "folder for <name>_trajectories.{png,svg}");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  RIGLOC_CHECK_INPUT(flags.GetDouble("rpe-delta") > 0, "flag --rpe-delta must be > 0");
  std::vector<StampedPose> ground_truth = ReadTumFile(flags.GetString("groundtruth"));
  RIGLOC_CHECK_INPUT(!ground_truth.empty(), flags.GetString("groundtruth"), ": no poses");
  std::sort(ground_truth.begin(), ground_truth.end(),
            [](const auto& a, const auto& b) { return a.timestamp < b.timestamp; });
  const double delta = flags.GetDouble("rpe-delta");
  std::vector<std::vector<StampedPose>> poses;
  std::vector<std::string> names;
  poses.push_back(ReadTumFile(flags.GetString("fused")));
  names.push_back("fused");
  if (!flags.GetString("localization").empty()) {
    poses.push_back(ReadTumFile(flags.GetString("localization")));
    names.push_back("localization");
  }
  std::vector<VioMotion> motions;
  if (!flags.GetString("vio").empty()) {
    motions = ReadVioMotions(flags.GetString("vio"));
    poses.push_back(IntegrateVio(ground_truth.front(), motions));
    names.push_back("vio-only");
  }
  std::vector<CalibrationSample> calibration;  // checked before anything is printed
  if (!flags.GetString("covariance").empty()) {
    calibration = CalibrationSamples(ground_truth, poses[0], ReadCovarianceFile(flags.GetString("covariance")));
    RIGLOC_CHECK_INPUT(!calibration.empty(), flags.GetString("covariance"),
                       ": no covariance matches a fused pose and the ground truth by timestamp");
  }
  std::vector<TrajectoryMetrics> metrics;
  for (size_t k = 0; k < poses.size(); ++k)
    metrics.push_back(EvaluateTrajectory(names[k], ground_truth, poses[k], delta));
  std::cout << FormatTrajectoryTable(metrics);
  if (!motions.empty() && names[1] == "localization" && metrics[1].ate_rmse_m > 0) {
    // The best any causal fusion can do with this VIO's white noise (its median sigma per
    // motion) and localizations of this ATE, at the mean number of motions per localization.
    std::vector<double> sigmas;
    for (const VioMotion& motion : motions)
      if (motion.timestamp_curr <= ground_truth.back().timestamp + 1e-6) sigmas.push_back(motion.sigma_translation);
    const double sigma = sigmas.empty() ? 0.0 : Percentile(sigmas, 0.5);
    if (sigma > 0) {
      const double steps = std::max(1.0, static_cast<double>(sigmas.size()) / poses[1].size());
      std::printf("bound: %.3f m, the ATE of the best causal fusion of this VIO (%.4f m per motion) "
                  "with localizations of this ATE every %.1f motions (fused: %.3f m)\n",
                  CausalFusionAteBound(sigma, metrics[1].ate_rmse_m, steps), sigma, steps,
                  metrics[0].ate_rmse_m);
    }
  }
  if (!calibration.empty())
    std::cout << kCalibrationLegend << FormatCalibration("fused", SummarizeCalibration(calibration));
  if (!flags.GetString("out-dir").empty()) {
    const std::filesystem::path dir = flags.GetString("out-dir");
    std::filesystem::create_directories(dir);
    if (!calibration.empty()) {
      const std::string path = (dir / (flags.GetString("name") + "_calibration")).string();
      PlotCalibration(path, flags.GetString("name") + ": stated 68 % accuracy against the true error",
                      {{"fused", calibration}});
      std::printf("wrote %s.{png,svg}\n", path.c_str());
    }
    std::vector<PlottedTrajectory> plotted;
    for (size_t k = 0; k < poses.size(); ++k)
      plotted.push_back({&metrics[k], &poses[k], names[k] == "localization"});
    const std::string path = (dir / (flags.GetString("name") + "_trajectories")).string();
    PlotTrajectories(path, flags.GetString("name"), ground_truth, plotted);
    std::printf("wrote %s.{png,svg}\n", path.c_str());
  }
  return 0;
}

// Poses are paired by timestamp: two with the same one would pair the wrong poses.
void CheckDistinctTimestamps(const std::vector<StampedPose>& poses, const std::string& path) {
  std::vector<double> times;
  for (const StampedPose& pose : poses) times.push_back(pose.timestamp);
  std::sort(times.begin(), times.end());
  for (size_t i = 1; i < times.size(); ++i)
    RIGLOC_CHECK_INPUT(times[i] - times[i - 1] > 1e-3, path, ": two poses at timestamp ",
                       std::to_string(times[i]), " (within 1 ms): timestamps must be distinct");
}

int Eval(const std::vector<std::string>& args) {
  if (!args.empty() && args[0] == "fusion") return EvalFusion({args.begin() + 1, args.end()});
  Flags flags(
      "rigloc eval --groundtruth FILE --estimate FILE [--stats FILE] [--name NAME] [--out-dir "
      "DIR]\nPrints the paper's error-class table; writes per-frame CSV and a trajectory plot.");
  flags.AddRequired("groundtruth", "TUM ground truth (world_from_rig)");
  flags.AddRequired("estimate", "TUM estimates (world_from_rig); missing frames count as failures");
  flags.AddString("stats", "", "per-frame statistics CSV (for runtimes)");
  flags.AddString("covariance", "",
                  "the estimates' covariances (rigloc localize --out-covariance): prints whether "
                  "they are calibrated and, with --out-dir, plots it");
  flags.AddString("name", "run", "name of the run in the table");
  flags.AddString("out-dir", "", "folder for <name>_frames.csv and <name>_trajectory.{png,svg}");
  flags.AddString("position", "3d",
                  "position error in 3d, or on the ground-plane (x, y; the paper's vehicle tables)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const PositionError position = PositionErrorFromName(flags.GetString("position"), "flag --position");
  const auto ground_truth = ReadTumFile(flags.GetString("groundtruth"));
  RIGLOC_CHECK_INPUT(!ground_truth.empty(), flags.GetString("groundtruth"), ": no poses");
  const auto estimates = ReadTumFile(flags.GetString("estimate"));
  CheckDistinctTimestamps(ground_truth, flags.GetString("groundtruth"));
  CheckDistinctTimestamps(estimates, flags.GetString("estimate"));
  std::vector<FrameStats> stats;
  if (!flags.GetString("stats").empty()) stats = ReadFrameStatsCsv(flags.GetString("stats"));
  const std::string name = flags.GetString("name");
  const EvaluationSummary summary = Evaluate(name, ground_truth, estimates, stats, 1e-3, position);
  std::vector<CalibrationSample> calibration;  // checked before anything is printed
  if (!flags.GetString("covariance").empty()) {
    calibration = CalibrationSamples(ground_truth, estimates, ReadCovarianceFile(flags.GetString("covariance")));
    RIGLOC_CHECK_INPUT(!calibration.empty(), flags.GetString("covariance"),
                       ": no covariance matches an estimate and the ground truth by timestamp");
  }
  std::cout << FormatEvaluationTable({summary});
  if (!calibration.empty())
    std::cout << kCalibrationLegend << FormatCalibration(name, SummarizeCalibration(calibration));
  if (!flags.GetString("out-dir").empty()) {
    const std::filesystem::path dir = flags.GetString("out-dir");
    std::filesystem::create_directories(dir);
    if (!calibration.empty()) {
      const std::string path = (dir / (name + "_calibration")).string();
      PlotCalibration(path, name + ": stated 68 % accuracy against the true error", {{name, calibration}});
      std::printf("wrote %s.{png,svg}\n", path.c_str());
    }
    WriteEvaluationCsv((dir / (name + "_frames.csv")).string(), summary);
    PlotTrajectory((dir / (name + "_trajectory")).string(), name, ground_truth, estimates, summary);
    std::printf("wrote %s and %s.{png,svg}\n", (dir / (name + "_frames.csv")).c_str(),
                (dir / (name + "_trajectory")).c_str());
  }
  return 0;
}

// Appends a credential (server/credentials.h) to a tokens file and prints its token once; the
// file keeps only the token's SHA-256. A running server picks it up on SIGHUP.
int TokenNew(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc token new --file FILE --vehicles ID,ID,...|* [--role vehicle|operator] [--name NAME]\n"
      "Appends a credential to FILE (created with mode 0600) and prints its bearer token once.");
  flags.AddRequired("file", "the server's tokens file (rigloc-server --tokens)");
  flags.AddRequired("vehicles", "vehicle ids the credential may act for, comma-separated, or *");
  flags.AddString("role", "vehicle", "vehicle, or operator (also the operator RPCs)");
  flags.AddString("name", "", "a name for logs (one word)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const Role role = RoleFromName(flags.GetString("role"), "flag --role");
  const std::vector<std::string> vehicles = SplitComma(flags.GetString("vehicles"));
  if (std::filesystem::exists(flags.GetString("file")))
    CredentialStore::Load(flags.GetString("file"));  // refuse to append to a malformed file
  const std::string token = NewToken();
  AppendCredentialLine(flags.GetString("file"),
                       CredentialLine(token, role, vehicles, flags.GetString("name")));
  std::cout << token << "\n";
  return 0;
}

// Long work reports what it cost when it ends: wall time and the process's peak resident memory.
CommandSet::Run ReportingCost(const char* what, CommandSet::Run run) {
  return [what, run](const std::vector<std::string>& args) {
    const Timer timer;
    const int code = run(args);
    struct rusage usage {};
    ::getrusage(RUSAGE_SELF, &usage);
    if (code == 0)
      spdlog::info("{} done in {:.1f} s, peak resident memory {:.0f} MB", what, timer.ElapsedMs() / 1000,
                   usage.ru_maxrss / 1024.0);
    return code;
  };
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();  // before any thread starts (core/util/allocator.h)
  rigloc::LogToStderr();
  using namespace rigloc;
  CommandSet commands("rigloc", "rigloc COMMAND [flags]   (rigloc COMMAND --help for the flags of a command)");
  commands.Add("sim", "generate a synthetic driving world", ReportingCost("sim", Sim));
  commands.Add("map build", "build a map from a COLMAP model and database.db", ReportingCost("map build", MapBuild));
  commands.Add("map colmap", "map images with known poses through COLMAP 3.8, then build the map", MapColmap);
  commands.Add("map info", "describe a map file", MapInfo);
  commands.Add("query colmap", "query frames from real images (COLMAP features, a rig description)",
               QueryColmap);
  commands.Add("localize", "localize a query traversal offline, without the server", Localize);
  commands.Add("eval", "evaluate poses against ground truth: table, CSV and plot; "
               "'eval fusion': ATE/RPE of fused, localization-only and VIO-only trajectories", Eval);
  commands.Add("token new", "append a credential to a server's tokens file and print its token once",
               TokenNew);
  const std::vector<std::string> args(argv + 1, argv + argc);
  return RunReportingInputErrors("rigloc", [&] { return commands.Dispatch(args); });
}

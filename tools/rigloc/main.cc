// rigloc: the offline tool.
//   sim        generate a synthetic driving world (map model + database, query traversals)
//   map build  build a localization map from a COLMAP model and its database.db
//   map info   describe a map file
//   localize   localize a query traversal offline (no server), writing poses and statistics
//   eval       evaluate estimated poses against ground truth (table, CSV, plot)
#include <spdlog/spdlog.h>

#include <cstdio>
#include <cmath>
#include <algorithm>
#include <filesystem>
#include <optional>
#include <fstream>
#include <iostream>
#include <sstream>

#include "core/eval/evaluation.h"
#include "core/eval/plot.h"
#include "core/eval/trajectory.h"
#include "core/localizer/localizer.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/sim/world.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/progress.h"

namespace rigloc {
namespace {

constexpr const char* kUsage =
    "rigloc COMMAND [flags]   (rigloc COMMAND --help for the flags of a command)\n"
    "commands:\n"
    "  sim        generate a synthetic driving world\n"
    "  map build  build a map from a COLMAP model and database.db\n"
    "  map info   describe a map file\n"
    "  localize   localize a query traversal offline, without the server\n"
    "  eval       evaluate poses against ground truth: table, CSV and plot\n"
    "  eval fusion  ATE/RPE of fused, localization-only and VIO-only trajectories, plot";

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
  flags.AddString("camera-model", defaults.camera_model, "PINHOLE or OPENCV_FISHEYE");
  flags.AddDouble("focal", defaults.focal_length, "focal length, pixels");
  flags.AddString("rig-layout", defaults.rig_layout, "front-left-rear-right or left-rear-right");
  flags.AddDouble("map-spacing", defaults.map_frame_spacing, "metres between mapping frames");
  flags.AddInt("width", defaults.image_width, "image width, pixels");
  flags.AddInt("height", defaults.image_height, "image height, pixels");
  flags.AddDouble("facade-density", defaults.facade_density, "points per m^2 of facade");
  flags.AddInt("features-per-camera", defaults.max_features_per_camera, "maximum query features per camera");
  flags.AddDouble("query-spacing", defaults.query_frame_spacing, "metres between query frames");
  flags.AddString("conditions", "sunny,overcast", "comma-separated query conditions");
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
  RIGLOC_CHECK_INPUT(!options.conditions.empty(), "flag --conditions is empty");
  RIGLOC_CHECK_INPUT(flags.GetInt("features-per-camera") >= 1,
                     "flag --features-per-camera must be >= 1");
  options.max_features_per_camera = static_cast<int>(flags.GetInt("features-per-camera"));
  const SimWorld world = SimulateWorld(options);
  WriteWorld(world, flags.GetString("out"), flags.GetBool("text-model"));
  std::printf("world written to %s: %zu points, %zu mapping images, %zu map points\n",
              flags.GetString("out").c_str(), world.points.size(), world.model.images.size(),
              world.model.points3D.size());
  return 0;
}

int MapBuild(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc map build --model DIR --database FILE --out FILE [flags]\n"
      "Builds a localization map from a COLMAP sparse model and its feature database.");
  MapBuilderOptions defaults;
  flags.AddRequired("model", "COLMAP sparse model folder (cameras/images/points3D .bin or .txt)");
  flags.AddRequired("database", "COLMAP database.db with keypoints and descriptors");
  flags.AddRequired("out", "map file to write (.rlm)");
  flags.AddInt("words", defaults.num_words, "vocabulary size");
  flags.AddInt("pq-subspaces", defaults.pq_subspaces, "PQ sub-spaces (code bytes per entry)");
  flags.AddInt("descriptors-per-point", defaults.max_descriptors_per_point,
               "track descriptors used per point");
  flags.AddString("assignment", "two-level", "word assignment: two-level (exact, coarse cells) or flann");
  flags.AddInt("coarse-candidates", defaults.coarse_candidates, "two-level: coarse cells searched");
  flags.AddInt("flann-checks", defaults.flann_checks, "flann: leaves checked per word assignment");
  flags.AddInt("seed", static_cast<long long>(defaults.seed), "random seed");
  flags.AddInt("threads", defaults.num_threads, "worker threads");
  flags.AddString("geo-origin", "",
                  "LAT,LON,ALT (degrees, metres): geodetic origin of the model frame (ENU), or a "
                  "file holding 'LAT LON ALT' (rigloc sim writes map/geo_origin.txt)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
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
  RIGLOC_CHECK_INPUT(assignment == "two-level" || assignment == "flann", "flag --assignment: '",
                     assignment, "' is not two-level or flann");
  options.assignment =
      assignment == "flann" ? WordAssignment::kFlann : WordAssignment::kTwoLevel;
  options.seed = static_cast<uint64_t>(flags.GetInt("seed"));
  options.num_threads = static_cast<int>(flags.GetInt("threads"));
  const Map map = BuildMap(flags.GetString("model"), flags.GetString("database"), options);
  WriteMapFile(flags.GetString("out"), map);
  std::printf("map written to %s\n%s", flags.GetString("out").c_str(),
              FormatMapStats(ComputeMapStats(map), map).c_str());
  return 0;
}

int MapInfo(const std::vector<std::string>& args) {
  Flags flags("rigloc map info --map FILE\nDescribes a map file.");
  flags.AddRequired("map", "map file (.rlm)");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const Map map = ReadMapFile(flags.GetString("map"));
  std::printf("map %s (format v%u)\n%s", flags.GetString("map").c_str(), kMapFileVersion,
              FormatMapStats(ComputeMapStats(map), map).c_str());
  return 0;
}

int Localize(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc localize --map FILE --query DIR --out-poses FILE --out-stats FILE\n"
      "Localizes every frame of a query traversal in-process (the server's code path without "
      "gRPC).");
  flags.AddRequired("map", "map file (.rlm)");
  flags.AddRequired("query", "query traversal folder");
  flags.AddRequired("out-poses", "TUM output of world_from_rig");
  flags.AddRequired("out-stats", "CSV output of per-frame statistics");
  flags.AddDouble("inlier-threshold-px", 4.0, "RANSAC inlier threshold, pixels");
  flags.AddDouble("ratio", 0.7, "2D-3D ratio test threshold");
  flags.AddString("mode", "rig", "rig, exhaustive, active-search-gc or active-search-mono");
  flags.AddBool("parallel", true, "rig mode: pose estimation on its own thread");
  flags.AddString("prior", "", "GPS priors file (T X Y Z HEADING_DEG ...; e.g. the query's gps.txt), "
                  "one per frame, for candidate filtering");
  flags.AddDouble("prior-position-m", 50, "with --prior: position uncertainty d, metres");
  flags.AddDouble("prior-heading-deg", 10, "with --prior: heading uncertainty theta, degrees");
  flags.AddBool("verbose", false, "print why frames failed");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const LocalizationMode mode = ModeFromName(flags.GetString("mode"));
  const Map map = ReadMapFile(flags.GetString("map"));
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  LocalizerOptions options;
  options.max_reprojection_error_px = flags.GetDouble("inlier-threshold-px");
  options.matching.ratio_2d3d = flags.GetDouble("ratio");
  options.active_search.ratio_2d3d = flags.GetDouble("ratio");
  options.mode = mode;
  options.parallel = flags.GetBool("parallel");
  const Localizer localizer(map, options);
  std::vector<GpsPrior> priors;
  if (!flags.GetString("prior").empty()) {
    priors = ReadGpsPriors(flags.GetString("prior"));
    RIGLOC_CHECK_INPUT(priors.size() == traversal.frames.size(), flags.GetString("prior"), ": has ",
                       priors.size(), " priors for ", traversal.frames.size(), " frames");
  }
  std::vector<StampedPose> poses;
  std::vector<FrameStats> stats;
  Progress progress("localizing", traversal.frames.size());
  for (size_t i = 0; i < traversal.frames.size(); ++i) {
    const auto& frame = traversal.frames[i];
    std::optional<PosePrior> prior;
    if (!priors.empty()) {
      prior.emplace();
      prior->position_in_world = priors[i].position_in_world;
      prior->heading = priors[i].heading;
      prior->position_uncertainty = flags.GetDouble("prior-position-m");
      prior->heading_uncertainty = flags.GetDouble("prior-heading-deg") * M_PI / 180;
      prior->Check("flag --prior-position-m / --prior-heading-deg");
    }
    const LocalizationResult result =
        localizer.Localize(traversal.rig, frame, mode, prior ? &*prior : nullptr);
    if (!result.success() && flags.GetBool("verbose"))
      std::fprintf(stderr, "frame t=%.3f: %s: %s\n", frame.timestamp,
                   StatusName(result.status).c_str(), result.reason.c_str());
    if (result.success()) poses.push_back({frame.timestamp, result.world_from_rig()});
    stats.push_back({frame.timestamp, StatusName(result.status), result.stats.time_total_ms,
                     result.stats.num_features, result.stats.num_matches,
                     result.stats.num_inliers});
    progress.Update(i + 1);
  }
  progress.Done();
  WriteTumFile(flags.GetString("out-poses"), poses);
  WriteFrameStatsCsv(flags.GetString("out-stats"), stats);
  std::printf("localized %zu of %zu frames\n", poses.size(), traversal.frames.size());
  return 0;
}

int EvalFusion(const std::vector<std::string>& args) {
  Flags flags(
      "rigloc eval fusion --groundtruth FILE --fused FILE [--localization FILE] [--vio FILE] "
      "[--out-dir DIR]\nATE (horizontal RMSE) and RPE of the fused, localization-only and "
      "VIO-only trajectories (the VIO integrated from the true start); plot of both.");
  flags.AddRequired("groundtruth", "TUM ground truth at camera rate (groundtruth_vio.txt)");
  flags.AddRequired("fused", "TUM fused poses (rigloc-client session: fused.tum)");
  flags.AddString("localization", "", "TUM localization-only poses (localization.tum)");
  flags.AddString("vio", "", "VIO motions (vio.txt) for the VIO-only trajectory");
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
  if (!flags.GetString("vio").empty()) {
    poses.push_back(IntegrateVio(ground_truth.front(), ReadVioMotions(flags.GetString("vio"))));
    names.push_back("vio-only");
  }
  std::vector<TrajectoryMetrics> metrics;
  for (size_t k = 0; k < poses.size(); ++k)
    metrics.push_back(EvaluateTrajectory(names[k], ground_truth, poses[k], delta));
  std::cout << FormatTrajectoryTable(metrics);
  if (!flags.GetString("out-dir").empty()) {
    const std::filesystem::path dir = flags.GetString("out-dir");
    std::filesystem::create_directories(dir);
    std::vector<PlottedTrajectory> plotted;
    for (size_t k = 0; k < poses.size(); ++k)
      plotted.push_back({&metrics[k], &poses[k], names[k] == "localization"});
    const std::string path = (dir / (flags.GetString("name") + "_trajectories")).string();
    PlotTrajectories(path, flags.GetString("name"), ground_truth, plotted);
    std::printf("wrote %s.{png,svg}\n", path.c_str());
  }
  return 0;
}

int Eval(const std::vector<std::string>& args) {
  if (!args.empty() && args[0] == "fusion") return EvalFusion({args.begin() + 1, args.end()});
  Flags flags(
      "rigloc eval --groundtruth FILE --estimate FILE [--stats FILE] [--name NAME] [--out-dir "
      "DIR]\nPrints the paper's error-class table; writes per-frame CSV and a trajectory plot.");
  flags.AddRequired("groundtruth", "TUM ground truth (world_from_rig)");
  flags.AddRequired("estimate", "TUM estimates (world_from_rig); missing frames count as failures");
  flags.AddString("stats", "", "per-frame statistics CSV (for runtimes)");
  flags.AddString("name", "run", "name of the run in the table");
  flags.AddString("out-dir", "", "folder for <name>_frames.csv and <name>_trajectory.{png,svg}");
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  const auto ground_truth = ReadTumFile(flags.GetString("groundtruth"));
  RIGLOC_CHECK_INPUT(!ground_truth.empty(), flags.GetString("groundtruth"), ": no poses");
  const auto estimates = ReadTumFile(flags.GetString("estimate"));
  std::vector<FrameStats> stats;
  if (!flags.GetString("stats").empty()) stats = ReadFrameStatsCsv(flags.GetString("stats"));
  const std::string name = flags.GetString("name");
  const EvaluationSummary summary = Evaluate(name, ground_truth, estimates, stats);
  std::cout << FormatEvaluationTable({summary});
  if (!flags.GetString("out-dir").empty()) {
    const std::filesystem::path dir = flags.GetString("out-dir");
    std::filesystem::create_directories(dir);
    WriteEvaluationCsv((dir / (name + "_frames.csv")).string(), summary);
    PlotTrajectory((dir / (name + "_trajectory")).string(), name, ground_truth, estimates, summary);
    std::printf("wrote %s and %s.{png,svg}\n", (dir / (name + "_frames.csv")).c_str(),
                (dir / (name + "_trajectory")).c_str());
  }
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  using namespace rigloc;
  std::vector<std::string> args(argv + 1, argv + argc);
  if (args.empty() || args[0] == "--help" || args[0] == "-h") {
    std::cout << kUsage << "\n";
    return args.empty() ? 2 : 0;
  }
  try {
    const std::string command = args[0];
    if (command == "sim") return Sim({args.begin() + 1, args.end()});
    if (command == "localize") return Localize({args.begin() + 1, args.end()});
    if (command == "eval") return Eval({args.begin() + 1, args.end()});
    if (command == "map") {
      RIGLOC_CHECK_INPUT(args.size() >= 2, "'rigloc map' needs a subcommand: build or info");
      if (args[1] == "build") return MapBuild({args.begin() + 2, args.end()});
      if (args[1] == "info") return MapInfo({args.begin() + 2, args.end()});
      ThrowInputError("unknown map subcommand '", args[1], "' (build, info)");
    }
    ThrowInputError("unknown command '", command, "' (sim, map build, map info, localize, eval)");
  } catch (const InputError& error) {
    std::cerr << "rigloc: " << error.what() << "\n";
    return 2;
  }
}

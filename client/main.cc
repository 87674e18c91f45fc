// rigloc-client: a vehicle-side client for rigloc-server.
//   health    grpc.health.v1 check
//   map-info  describe the server's map
//   stats     the server's counters since its start (JSON)
//   replay    stream a query traversal frame by frame and write the poses (TUM) and statistics
//   session   replay a traversal as a vehicle's streaming session: frames, VIO and GPS in time
//             order; write fused and localization poses, per-frame statistics, VIO latencies
//   load      many vehicles' sessions at once (own connection each); a table per vehicle count
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <numeric>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <mutex>
#include <thread>

#include <cstdio>
#include <iostream>

#include "core/util/allocator.h"
#include "core/eval/evaluation.h"
#include <opencv2/core/utils/logger.hpp>

#include "core/features/image_folder.h"
#include "core/features/sift.h"
#include "core/util/timer.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/util/error.h"
#include "core/util/commands.h"
#include "core/map/tiles.h"
#include "core/util/flags.h"
#include "core/util/progress.h"
#include "core/util/statistics.h"
#include "core/io/binary_io.h"
#include "core/util/strings.h"
#include "core/eval/chart.h"
#include "core/eval/trajectory.h"
#include "core/util/logging.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "proto/convert.h"
#include "rigloc/v1/rigloc.grpc.pb.h"
#include "client/session_replay.h"

namespace rigloc {
namespace {


std::chrono::system_clock::time_point Deadline(double seconds) {
  return std::chrono::system_clock::now() +
         std::chrono::milliseconds(static_cast<long>(seconds * 1000));
}

[[noreturn]] void FailRpc(const std::string& what, const grpc::Status& status) {
  ThrowInputError(what, " failed: ", status.error_message(), " (gRPC code ",
                  static_cast<int>(status.error_code()), ")");
}

// --tls-ca, --tls-cert, --tls-key, --token-file (docs/API.md, "Credentials").
ChannelSecurity SecurityFromFlags(const Flags& flags) {
  ChannelSecurity security;
  if (!flags.GetString("tls-ca").empty()) security.ca_pem = ReadFileBytes(flags.GetString("tls-ca"));
  security.server_name = flags.GetString("tls-server-name");
  RIGLOC_CHECK_INPUT(security.server_name.empty() || !security.ca_pem.empty(),
                     "flag --tls-server-name needs --tls-ca");
  RIGLOC_CHECK_INPUT(flags.GetString("tls-cert").empty() == flags.GetString("tls-key").empty(),
                     "flags --tls-cert and --tls-key go together");
  if (!flags.GetString("tls-cert").empty()) {
    RIGLOC_CHECK_INPUT(!security.ca_pem.empty(), "flag --tls-cert needs --tls-ca (the server's CA)");
    security.cert_pem = ReadFileBytes(flags.GetString("tls-cert"));
    security.key_pem = ReadFileBytes(flags.GetString("tls-key"));
  }
  if (!flags.GetString("token-file").empty()) {
    RIGLOC_CHECK_INPUT(!security.ca_pem.empty(),
                       "flag --token-file needs --tls-ca: a token is only sent over TLS");
    const std::vector<std::string> words = SplitWhitespace(ReadFileBytes(flags.GetString("token-file")));
    RIGLOC_CHECK_INPUT(words.size() == 1, flags.GetString("token-file"),
                       ": expected one token (as 'rigloc token new' printed it)");
    security.token = words[0];
  }
  return security;
}

int Health(const Flags& flags) {
  auto stub = grpc::health::v1::Health::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  grpc::health::v1::HealthCheckRequest request;
  grpc::health::v1::HealthCheckResponse response;
  const grpc::Status status = stub->Check(&context, request, &response);
  if (!status.ok()) FailRpc("health check of " + flags.GetString("server"), status);
  const bool serving = response.status() == grpc::health::v1::HealthCheckResponse::SERVING;
  std::cout << (serving ? "SERVING" : "NOT_SERVING") << "\n";
  return serving ? 0 : 1;
}

// GetMapInfo of --server (fails the command, naming `what`, when the call fails).
v1::MapInfo FetchMapInfo(const Flags& flags, const std::string& what) {
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  v1::MapInfo info;
  const grpc::Status status = stub->GetMapInfo(&context, v1::GetMapInfoRequest(), &info);
  if (!status.ok()) FailRpc(what, status);
  return info;
}

int MapInfo(const Flags& flags) {
  const v1::MapInfo info = FetchMapInfo(flags, "GetMapInfo");
  std::cout << "map          " << info.map_path() << " (format v" << info.map_file_version()
            << ", id " << info.map_id() << ", generation " << info.generation() << ")\n";
  if (info.num_tiles() > 1)
    std::cout << "tiles        " << info.num_tiles() << " of " << info.tile_size_m() << " m (margin "
              << info.tile_margin_m() << " m; the counts below are summed over them)\n";
  if (!info.tile_loading().empty()) {
    std::cout << "tiles read   " << info.tiles_loaded() << " of " << info.num_tiles() << " (--tile-loading "
              << info.tile_loading() << "; points count every tile, the other counts the tiles read)\n";
    for (const std::string& error : info.tile_errors()) std::cout << "tile error   " << error << "\n";
  }
  if (!info.region().empty())
    std::cout << "region       " << info.region() << " (regions of " << info.region_tiles() << " x "
              << info.region_tiles() << " tiles)\n";
  std::cout << "points       " << info.num_points() << "\n"
            << "images       " << info.num_images() << "\n"
            << "words        " << info.num_words() << " (" << info.empty_words() << " empty)\n"
            << "entries      " << info.num_entries() << "\n"
            << "list sizes   mean " << info.list_size_mean() << ", median "
            << info.list_size_median() << ", p99 " << info.list_size_p99() << ", max "
            << info.list_size_max() << "\n";
  for (const auto& [part, bytes] : info.bytes()) std::cout << "bytes        " << part << " " << bytes << "\n";
  for (const auto& [key, value] : info.metadata()) std::cout << "meta         " << key << " = " << value << "\n";
  return 0;
}

// The server's counters as JSON (field names as in the proto, zeros included), as grpcurl shows them.
int ServerStats(const Flags& flags) {
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  v1::ServerStats stats;
  const grpc::Status status = stub->GetServerStats(&context, v1::GetServerStatsRequest(), &stats);
  if (!status.ok()) FailRpc("GetServerStats", status);
  google::protobuf::util::JsonPrintOptions options;
  options.add_whitespace = true;
  options.always_print_primitive_fields = true;
  options.preserve_proto_field_names = true;
  std::string json;
  google::protobuf::util::MessageToJsonString(stats, &json, options);
  std::cout << json << "\n";
  return 0;
}

// ReloadMap: waits for the load (--timeout covers it) and prints the map now served.
int ReloadMap(const Flags& flags) {
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  v1::ReloadMapRequest request;
  request.set_map_file(flags.GetString("map-file"));
  request.set_force(flags.GetBool("force"));
  v1::ReloadMapResponse response;
  const grpc::Status status = stub->ReloadMap(&context, request, &response);
  if (!status.ok()) FailRpc("ReloadMap", status);
  std::cout << "serving " << response.map().map_path() << " (id " << response.map().map_id()
            << ", generation " << response.map().generation() << ", " << response.map().num_points()
            << " points), was generation " << response.previous_generation() << "; loaded in "
            << response.load_s() << " s";
  if (response.sessions_ended() > 0) std::cout << "; " << response.sessions_ended() << " sessions ended (frame changed)";
  std::cout << "\n";
  return 0;
}

v1::LocalizationMode ModeFlag(const std::string& mode) {
  if (mode.empty()) return v1::LOCALIZATION_MODE_UNSPECIFIED;
  if (mode == "rig") return v1::LOCALIZATION_MODE_RIG;
  if (mode == "exhaustive") return v1::LOCALIZATION_MODE_EXHAUSTIVE;
  if (mode == "active-search-gc") return v1::LOCALIZATION_MODE_ACTIVE_SEARCH_GC;
  if (mode == "active-search-mono") return v1::LOCALIZATION_MODE_ACTIVE_SEARCH_MONO;
  ThrowInputError("flag --mode: '", mode, "' is not a known mode");
}

// The SIFT flags of the commands that start from images (AddSiftFlags), checked.
SiftOptions SiftFromFlags(const Flags& flags) {
  SiftOptions sift;
  sift.max_features = static_cast<int>(flags.GetInt("max-features"));
  sift.max_image_size = static_cast<int>(flags.GetInt("max-image-size"));
  std::string error;
  RIGLOC_CHECK_INPUT(sift.IsValid(&error), "flags --max-features / --max-image-size: ", error);
  return sift;
}

// One rig frame from camera images: SIFT extracted here with OpenCV, normalized as the map's
// features are (core/features/sift.h), sent as one Localize call. Prints the status, the pose
// as a TUM line (t tx ty tz qx qy qz qw, world_from_rig) and the inliers per camera.
int LocalizeImages(const Flags& flags) {
  // Errors are ours, one line each: OpenCV's own warnings (an undecodable file) would add one.
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_ERROR);
  const SiftOptions sift = SiftFromFlags(flags);  // the flags before any file
  const RigCalibration rig = ReadRigCalibration(flags.GetString("rig"));
  const std::vector<std::string> paths = SplitCommas(flags.GetString("images"));
  for (const std::string& path : paths)
    RIGLOC_CHECK_INPUT(!path.empty(), "flag --images: an empty file name in '",
                       flags.GetString("images"), "'");
  RIGLOC_CHECK_INPUT(paths.size() == rig.cameras.size(), "flag --images: ", paths.size(),
                     " images for a rig of ", rig.cameras.size(), " cameras (",
                     flags.GetString("rig"), "); give one per camera, in the rig's order");
  std::vector<double> extraction;
  const RigFrame frame = ExtractRigFrame({flags.GetDouble("timestamp"), paths}, rig, sift, &extraction);
  const double extraction_ms = std::accumulate(extraction.begin(), extraction.end(), 0.0);
  CheckRigFrame(frame, rig, "frame from --images");
  v1::LocalizeRequest request;
  ToProto(rig, request.mutable_rig());
  ToProto(frame, request.mutable_frame());
  request.mutable_options()->set_return_inliers(false);
  request.mutable_options()->set_mode(ModeFlag(flags.GetString("mode")));
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  v1::LocalizeResponse response;
  const grpc::Status status = stub->Localize(&context, request, &response);
  if (!status.ok()) FailRpc("Localize", status);
  std::fprintf(stderr, "features:");
  for (const FeatureSet& set : frame.cameras) std::fprintf(stderr, " %zu", set.size());
  std::fprintf(stderr, " (SIFT with OpenCV, %.0f ms); server: %.1f ms, %u inliers (%s per camera)\n",
               extraction_ms, response.stats().time_total_ms(), response.stats().num_inliers(),
               JoinSemicolons(response.stats().inliers_per_camera()).c_str());
  std::printf("%s: %s\n", v1::LocalizationStatus_Name(response.status()).c_str(),
              response.reason().c_str());
  if (response.status() != v1::LOCALIZATION_STATUS_LOCALIZED) return 1;
  const Rigid3d world_from_rig = FromProto(response.world_from_rig(), "response.world_from_rig");
  std::printf("%s\n", FormatTumLine({frame.timestamp, world_from_rig}).c_str());
  return 0;
}

int Replay(const Flags& flags) {
  RIGLOC_CHECK_INPUT(flags.GetInt("max-frames") >= 0, "flag --max-frames must be >= 0");
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  v1::LocalizeRequest request;
  ToProto(traversal.rig, request.mutable_rig());
  request.mutable_options()->set_return_inliers(flags.GetBool("inliers"));
  request.mutable_options()->set_mode(ModeFlag(flags.GetString("mode")));
  const size_t num_frames = FramesToReplay(traversal, static_cast<size_t>(flags.GetInt("max-frames")));
  std::vector<StampedPose> poses;
  std::vector<FrameStats> stats;
  Progress progress("replaying " + flags.GetString("query"), num_frames);
  size_t localized = 0;
  for (size_t i = 0; i < num_frames; ++i) {
    ToProto(traversal.frames[i], request.mutable_frame());
    if (flags.GetBool("prior")) {
      RIGLOC_CHECK_INPUT(i < traversal.gps.size(), flags.GetString("query"),
                         ": --prior needs a GPS prior per frame (gps.txt has ", traversal.gps.size(), ")");
      ToProto(traversal.gps[i], request.mutable_prior());
    }
    grpc::ClientContext context;
    context.set_deadline(Deadline(flags.GetDouble("timeout")));
    v1::LocalizeResponse response;
    const grpc::Status status = stub->Localize(&context, request, &response);
    if (!status.ok()) FailRpc("Localize of frame " + std::to_string(i), status);
    FrameStats frame_stats;
    frame_stats.timestamp = traversal.frames[i].timestamp;
    frame_stats.status = v1::LocalizationStatus_Name(response.status());
    frame_stats.runtime_ms = response.stats().time_total_ms();
    frame_stats.num_features = response.stats().num_features();
    frame_stats.num_matches = response.stats().num_matches();
    frame_stats.num_inliers = response.stats().num_inliers();
    frame_stats.inliers_per_camera = JoinSemicolons(response.stats().inliers_per_camera());
    frame_stats.calibration_suspects = JoinSemicolons(response.calibration_suspects());
    frame_stats.reason = response.reason();
    stats.push_back(frame_stats);
    if (response.status() == v1::LOCALIZATION_STATUS_LOCALIZED) {
      ++localized;
      poses.push_back({traversal.frames[i].timestamp,
                       FromProto(response.world_from_rig(), "response.world_from_rig")});
    }
    progress.Update(i + 1);
  }
  progress.Done();
  WriteTumFile(flags.GetString("out-poses"), poses);
  WriteFrameStatsCsv(flags.GetString("out-stats"), stats);
  std::printf("replayed %zu frames, %zu localized; poses in %s, statistics in %s\n", num_frames,
              localized, flags.GetString("out-poses").c_str(),
              flags.GetString("out-stats").c_str());
  return 0;
}

// Replays a traversal as one vehicle's session (client/session_replay.h) and writes what came back.
// `session --images`: the folder's rig frames with SIFT extracted here (core/features/
// image_folder.h) before the replay starts, with progress and the time per image; VIO and GPS
// from their files.
QueryTraversal TraversalFromImages(const Flags& flags) {
  cv::utils::logging::setLogLevel(cv::utils::logging::LOG_LEVEL_ERROR);
  RIGLOC_CHECK_INPUT(!flags.GetString("rig").empty() && !flags.GetString("vio").empty(),
                     "flag --images needs --rig (the calibration) and --vio (the motions)");
  const SiftOptions sift = SiftFromFlags(flags);  // the flags before any file
  QueryTraversal traversal;
  traversal.rig = ReadRigCalibration(flags.GetString("rig"));
  traversal.vio = ReadVioMotions(flags.GetString("vio"));
  if (!flags.GetString("gps-file").empty()) traversal.gps = ReadGpsPriors(flags.GetString("gps-file"));
  const ImageFolder folder = ListImageFolder(flags.GetString("images"), traversal.rig);
  size_t limit = folder.frames.size();
  if (flags.GetInt("max-frames") > 0) limit = std::min<size_t>(limit, flags.GetInt("max-frames"));
  std::vector<double> extraction_ms;
  Progress progress("extracting SIFT from the camera images", limit);
  for (size_t f = 0; f < limit; ++f) {
    traversal.frames.push_back(ExtractRigFrame(folder.frames[f], traversal.rig, sift, &extraction_ms));
    CheckRigFrame(traversal.frames.back(), traversal.rig, folder.frames[f].paths.front());
    progress.Update(f + 1);
  }
  progress.Done();
  std::fprintf(stderr, "%zu rig frames from %s (%zu images in no complete frame); SIFT %.0f ms per image (median)\n",
               traversal.frames.size(), flags.GetString("images").c_str(), folder.unused_images,
               Percentile(extraction_ms, 0.5));
  return traversal;
}

int Session(const Flags& flags) {
  const double speed = flags.GetDouble("speed");
  RIGLOC_CHECK_INPUT(speed >= 0 && std::isfinite(speed), "flag --speed must be >= 0");
  const long long detach_after = flags.GetInt("detach-after-frames");
  RIGLOC_CHECK_INPUT(detach_after >= 0 && flags.GetInt("max-frames") >= 0,
                     "flags --detach-after-frames and --max-frames must be >= 0");
  RIGLOC_CHECK_INPUT(flags.GetDouble("linger") >= 0 && flags.GetDouble("linger") <= 60,
                     "flag --linger must be within 0..60 seconds");
  RIGLOC_CHECK_INPUT(flags.GetInt("reconnects") >= 0 && flags.GetInt("reconnects") <= 1000,
                     "flag --reconnects must be within 0..1000, got ", flags.GetInt("reconnects"));
  RIGLOC_CHECK_INPUT(flags.GetString("query").empty() != flags.GetString("images").empty(),
                     "give one of --query (a query traversal) and --images (camera images)");
  RIGLOC_CHECK_INPUT(flags.GetString("region").find_first_of(" \t\r\n") == std::string::npos,
                     "flag --region '", flags.GetString("region"), "': no spaces");
  const QueryTraversal traversal = flags.GetString("images").empty()
                                       ? ReadQueryTraversal(flags.GetString("query"))
                                       : TraversalFromImages(flags);
  RIGLOC_CHECK_INPUT(!traversal.vio.empty(),
                     flags.GetString("images").empty() ? flags.GetString("query") : flags.GetString("vio"),
                     ": a session replay needs VIO motions (vio.txt)");
  const std::filesystem::path out_dir = flags.GetString("out-dir");
  std::filesystem::create_directories(out_dir);

  ReplayOptions options;
  options.vehicle = flags.GetString("vehicle");
  options.speed = speed;
  options.max_frames = static_cast<size_t>(flags.GetInt("max-frames"));
  options.gps = flags.GetBool("gps");
  options.mode = ModeFlag(flags.GetString("mode"));
  options.resume = flags.GetBool("resume");
  options.detach_after_frames = static_cast<size_t>(detach_after);
  options.linger_s = flags.GetDouble("linger");
  options.verbose = flags.GetBool("verbose");
  options.slack_s = flags.GetDouble("timeout");
  options.max_reconnects = static_cast<size_t>(flags.GetInt("reconnects"));
  options.region = flags.GetString("region");
  if (options.region == "auto") {
    // The region of the first GPS fix, by the regions of the server reached (any replica: a call
    // without a region goes to the proxy's default backend).
    options.region.clear();
    const v1::MapInfo info = FetchMapInfo(flags, "GetMapInfo (for --region auto)");
    if (info.region_tiles() > 0 && !traversal.gps.empty())
      options.region = Region::At(traversal.gps.front().position_in_world.head<2>(), info.tile_size_m(),
                                  static_cast<int>(info.region_tiles())).Name();
    std::fprintf(stderr, "region: %s\n",
                 options.region.empty() ? "none (the server serves no region, or no GPS fix)"
                                        : (options.region + " (of the first GPS fix)").c_str());
  }
  const size_t num_frames = FramesToReplay(traversal, options.max_frames);
  Progress progress("session " + options.vehicle + " " + flags.GetString("query"), num_frames);
  options.on_frame_sent = [&](size_t sent) { progress.Update(sent); };
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), SecurityFromFlags(flags)));
  const ReplayReport report = ReplaySession(*stub, traversal, options);
  progress.Done();
  if (!report.status.ok()) FailRpc("Session", report.status);
  RIGLOC_CHECK_INPUT(report.opened, "Session: the server did not open the session");

  WriteTumFile((out_dir / "fused.tum").string(), report.fused);
  WriteCovarianceFile((out_dir / "fused_covariance.txt").string(), report.fused_covariances);
  WriteTumFile((out_dir / "localization.tum").string(), report.localizations);
  WriteCovarianceFile((out_dir / "localization_covariance.txt").string(), report.localization_covariances);
  WriteFrameStatsCsv((out_dir / "frames.csv").string(), report.frame_stats);
  {
    std::ostringstream latency;
    for (double ms : report.vio_latency_ms) latency << ms << "\n";
    WriteFileAtomically((out_dir / "vio_latency_ms.txt").string(), latency.str());
  }
  const auto& stats = report.closed.stats();
  std::printf("session %s (%s): sent %zu frames, %zu VIO motions; %zu frame results, %zu fused "
              "poses (+%zu from GPS), %zu errors, %zu reconnects\n",
              options.vehicle.c_str(), report.resumed ? "resumed" : "new", report.frames_sent,
              report.vio_sent, report.frame_stats.size(), report.fused.size(), report.gps_poses,
              report.errors, report.reconnects);
  if (!report.regions.empty()) {
    std::printf("regions: sent on to");
    for (const std::string& region : report.regions) std::printf(" %s", region.c_str());
    std::printf(" (CLOSE_CODE_REGION, resumed there)\n");
  }
  std::printf("fusion:");
  for (const auto& [name, count] : report.decisions) std::printf(" %s %zu", name.c_str() + 16, count);
  std::printf("\n");
  if (report.has_closed)
    std::printf("server: %s; %llu dropped frames, window solve median %.2f ms, VIO update "
                "median %.3f ms, p99 %.3f ms\n",
                report.closed.reason().c_str(),
                static_cast<unsigned long long>(stats.frames_dropped()),
                stats.window_solve_ms_median(), stats.vio_update_ms_median(),
                stats.vio_update_ms_p99());
  if (!report.vio_latency_ms.empty())
    std::printf("VIO update round trip (this client, network and scheduling included; the server's "
                "own time is above): median %.3f ms, p99 %.3f ms (%zu updates)\n",
                Percentile(report.vio_latency_ms, 0.5), Percentile(report.vio_latency_ms, 0.99),
                report.vio_latency_ms.size());
  std::printf("wrote %s/{fused.tum,fused_covariance.txt,localization.tum,localization_covariance.txt,frames.csv,vio_latency_ms.txt}\n",
              out_dir.c_str());
  return 0;
}


// Vehicle counts from "1,4,16": each within 1..kMaxLoadVehicles, strictly increasing.
constexpr long long kMaxLoadVehicles = 512;
std::vector<size_t> ParseVehicleCounts(const std::string& list) {
  std::vector<size_t> counts;
  std::string token;
  std::stringstream stream(list);
  while (std::getline(stream, token, ',')) {
    const long long n = ParseInt(token, "flag --vehicles: '" + token + "'");
    RIGLOC_CHECK_INPUT(n >= 1 && n <= kMaxLoadVehicles, "flag --vehicles: ", n,
                       " is not within 1..", kMaxLoadVehicles);
    RIGLOC_CHECK_INPUT(counts.empty() || static_cast<size_t>(n) > counts.back(),
                       "flag --vehicles: counts must increase, got ", n, " after ", counts.back());
    counts.push_back(static_cast<size_t>(n));
  }
  RIGLOC_CHECK_INPUT(!counts.empty(), "flag --vehicles: empty list (e.g. 1,4,16)");
  return counts;
}

// Unary load: for each count, that many clients at once (a connection each) send Localize
// calls for the traversal's frames back to back; one row per count with the throughput, the
// latency and every status code that came back (an admitted call is queued, never refused).
int LoadUnary(const Flags& flags, const std::vector<size_t>& counts) {
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  RIGLOC_CHECK_INPUT(!traversal.frames.empty(), flags.GetString("query"), ": no frames");
  const long long calls = flags.GetInt("calls-per-client");
  RIGLOC_CHECK_INPUT(calls >= 1 && calls <= 100000, "flag --calls-per-client must be within 1..100000");
  const ChannelSecurity security = SecurityFromFlags(flags);
  const v1::LocalizationMode mode = ModeFlag(flags.GetString("mode"));
  std::vector<v1::LocalizeRequest> requests(traversal.frames.size());
  for (size_t f = 0; f < traversal.frames.size(); ++f) {
    ToProto(traversal.rig, requests[f].mutable_rig());
    ToProto(traversal.frames[f], requests[f].mutable_frame());
    requests[f].mutable_options()->set_mode(mode);
    requests[f].mutable_options()->set_return_inliers(false);
  }
  std::printf("%8s %7s %7s %7s | %9s | %8s %8s | %s\n", "clients", "calls", "ok", "errors", "calls/s",
              "p50_ms", "p99_ms", "status codes");
  for (const size_t n : counts) {
    std::mutex mutex;
    std::vector<double> latency_ms;
    std::map<std::string, size_t> codes;
    std::vector<std::thread> clients;
    const auto start = std::chrono::steady_clock::now();
    for (size_t c = 0; c < n; ++c)
      clients.emplace_back([&, c] {
        auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server"), security, true));
        for (long long k = 0; k < calls; ++k) {
          grpc::ClientContext context;
          context.set_deadline(std::chrono::system_clock::now() +
                               std::chrono::milliseconds(static_cast<long long>(flags.GetDouble("timeout") * 1000)));
          v1::LocalizeResponse response;
          const auto sent = std::chrono::steady_clock::now();
          const grpc::Status status =
              stub->Localize(&context, requests[(c * 7 + k) % requests.size()], &response);
          const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - sent).count();
          std::lock_guard<std::mutex> lock(mutex);
          latency_ms.push_back(ms);
          ++codes[status.ok() ? "OK" : "code " + std::to_string(static_cast<int>(status.error_code()))];
        }
      });
    for (auto& client : clients) client.join();
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    std::string code_list;
    for (const auto& [code, count] : codes) code_list += code + " " + std::to_string(count) + "  ";
    const size_t ok = codes["OK"];
    std::printf("%8zu %7zu %7zu %7zu | %9.1f | %8.2f %8.2f | %s\n", n, latency_ms.size(), ok,
                latency_ms.size() - ok, latency_ms.size() / seconds, Percentile(latency_ms, 0.5),
                Percentile(latency_ms, 0.99), code_list.c_str());
    std::fflush(stdout);
  }
  return 0;
}

// Load test: for each vehicle count, that many vehicles replay the traversal as sessions at
// once, each over its own connection, their starts spread over one frame interval; one table
// row per count (client-side latencies include the client's own share of the machine).
// One load row: `count` vehicles' sessions at once, each on its own connection, staggered over
// a frame interval.
std::vector<ReplayReport> RunVehicles(size_t count, const QueryTraversal& traversal, ReplayOptions base,
                                      double frame_interval, const std::string& server,
                                      const ChannelSecurity& security, const std::string& run_id) {
  Progress progress("load: " + std::to_string(count) + " vehicles", count * base.max_frames);
  std::mutex progress_mutex;
  size_t frames_sent_total = 0;
  std::vector<ReplayReport> reports(count);
  std::vector<std::thread> vehicles;
  for (size_t v = 0; v < count; ++v)
    vehicles.emplace_back([&, v] {
      ReplayOptions options = base;
      options.vehicle = "load-" + run_id + "-" + std::to_string(count) + "-" + std::to_string(v);
      options.start_delay_s = frame_interval / base.speed * v / count;
      options.on_frame_sent = [&](size_t) {
        std::lock_guard<std::mutex> lock(progress_mutex);
        progress.Update(++frames_sent_total);
      };
      auto stub = v1::Localization::NewStub(MakeChannel(server, security, /*own_connection=*/true));
      reports[v] = ReplaySession(*stub, traversal, options);
    });
  for (auto& vehicle : vehicles) vehicle.join();
  progress.Done();
  return reports;
}

// The server's GetServerStats (needs an operator credential when the server checks them);
// nullopt when refused or unreachable.
std::optional<v1::ServerStats> ServerStatsOf(const std::string& server, const ChannelSecurity& security) {
  auto stub = v1::Localization::NewStub(MakeChannel(server, security));
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  v1::ServerStats stats;
  if (!stub->GetServerStats(&context, v1::GetServerStatsRequest(), &stats).ok()) return std::nullopt;
  return stats;
}

// A load row's figures over its vehicles' reports (failed sessions counted and listed).
struct LoadRow {
  size_t failed = 0, frames = 0, results = 0, dropped = 0, localized = 0, fused = 0, vio = 0;
  std::vector<double> loc_ms, frame_ms, vio_ms, solve_ms, ates;
  double server_vio_p99 = 0;
  // Failover (vehicles whose stream was lost and reopened): reconnects, errors, resume times,
  // fused ATE before and after the first loss.
  size_t reconnects = 0, reconnected = 0, errors = 0, resumed_from_store = 0;
  std::vector<double> resume_s, ate_before, ate_after;
};
LoadRow SummarizeLoad(const std::vector<ReplayReport>& reports, const std::vector<StampedPose>& truth,
                      size_t count, std::vector<std::string>* failures) {
  LoadRow row;
  for (const ReplayReport& report : reports) {
    if (!report.status.ok() || !report.opened) {
      ++row.failed;
      if (failures->size() < 5)
        failures->push_back(std::to_string(count) + " vehicles: " +
                            (report.status.ok() ? "session not opened" : report.status.error_message()));
      continue;
    }
    row.frames += report.frames_sent;
    row.results += report.frame_stats.size();
    row.dropped += report.closed.stats().frames_dropped();
    for (const FrameStats& stats : report.frame_stats) {
      row.localized += stats.status == "LOCALIZATION_STATUS_LOCALIZED";
      row.loc_ms.push_back(stats.runtime_ms);
    }
    row.frame_ms.insert(row.frame_ms.end(), report.frame_latency_ms.begin(), report.frame_latency_ms.end());
    row.vio_ms.insert(row.vio_ms.end(), report.vio_latency_ms.begin(), report.vio_latency_ms.end());
    row.fused += report.fused.size() + report.gps_poses;
    row.vio += report.vio_sent;
    if (report.has_closed) {
      row.solve_ms.push_back(report.closed.stats().window_solve_ms_median());
      row.server_vio_p99 = std::max(row.server_vio_p99, report.closed.stats().vio_update_ms_p99());
    }
    if (!truth.empty() && !report.fused.empty())
      row.ates.push_back(EvaluateTrajectory("fused", truth, report.fused).ate_rmse_m);
    row.errors += report.errors;
    row.reconnects += report.reconnects;
    if (report.reconnects > 0) {
      ++row.reconnected;
      row.resumed_from_store += report.resumed_from == "store";
      row.resume_s.insert(row.resume_s.end(), report.resume_s.begin(), report.resume_s.end());
      std::vector<StampedPose> before, after;
      for (const StampedPose& pose : report.fused)
        (pose.timestamp <= report.first_loss_t ? before : after).push_back(pose);
      if (!truth.empty() && before.size() > 10 && after.size() > 10) {
        row.ate_before.push_back(EvaluateTrajectory("before", truth, before).ate_rmse_m);
        row.ate_after.push_back(EvaluateTrajectory("after", truth, after).ate_rmse_m);
      }
    }
  }
  return row;
}

int Load(const Flags& flags) {
  if (!flags.GetString("unary").empty())
    return LoadUnary(flags, ParseVehicleCounts(flags.GetString("unary")));
  const std::vector<size_t> counts = ParseVehicleCounts(flags.GetString("vehicles"));
  const double speed = flags.GetDouble("speed");
  RIGLOC_CHECK_INPUT(speed > 0 && std::isfinite(speed), "flag --speed must be > 0 for a load test");
  RIGLOC_CHECK_INPUT(flags.GetInt("max-frames") >= 0, "flag --max-frames must be >= 0");
  RIGLOC_CHECK_INPUT(flags.GetDouble("linger") >= 0 && flags.GetDouble("linger") <= 60,
                     "flag --linger must be within 0..60 seconds");
  const v1::LocalizationMode mode = ModeFlag(flags.GetString("mode"));
  const ChannelSecurity security = SecurityFromFlags(flags);
  if (!flags.GetString("plot").empty()) {
    const std::filesystem::path folder =
        std::filesystem::absolute(flags.GetString("plot")).parent_path();
    RIGLOC_CHECK_INPUT(std::filesystem::is_directory(folder), "flag --plot: folder ",
                       folder.string(), " does not exist");
  }
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  RIGLOC_CHECK_INPUT(!traversal.vio.empty() && !traversal.frames.empty(), flags.GetString("query"),
                     ": a load test needs frames and VIO motions (frames.bin, vio.txt)");
  const std::string truth_path = flags.GetString("query") + "/groundtruth_vio.txt";
  const std::vector<StampedPose> truth =
      std::filesystem::exists(truth_path) ? ReadTumFile(truth_path) : std::vector<StampedPose>{};
  const size_t num_frames = FramesToReplay(traversal, static_cast<size_t>(flags.GetInt("max-frames")));
  const double frame_interval =
      traversal.frames.size() > 1
          ? (traversal.frames.back().timestamp - traversal.frames.front().timestamp) / (traversal.frames.size() - 1)
          : 1.0;
  const std::string server = flags.GetString("server");
  const std::string run_id = std::to_string(std::chrono::system_clock::now().time_since_epoch().count() % 1000000);

  std::printf("%8s %8s | %6s %7s %7s %6s | %7s %7s | %8s %8s | %7s %7s %7s | %7s %7s | %7s %7s\n",
              "vehicles", "failed", "frames", "results", "dropped", "loc%", "loc50", "loc99",
              "frame50", "frame99", "vio50", "vio99", "srv99", "solve50", "fused%", "ATE50", "ATEmax");
  std::vector<std::string> failures;
  ChartPanel latency{"latency [ms]", true, 0.1, 10000, {{"frame result p50", {}}, {"frame result p99", {}},
                                                       {"VIO round trip p99", {}}, {"VIO server p99 (worst session)", {}}}};
  ChartPanel drops{"frames dropped [%]", false, 0, 100, {{"dropped of sent", {}}}};
  for (size_t count : counts) {
    ReplayOptions base;
    base.speed = speed;
    base.max_frames = num_frames;
    base.mode = mode;
    base.linger_s = flags.GetDouble("linger");
    base.slack_s = flags.GetDouble("timeout");
    const std::optional<v1::ServerStats> stats_before = ServerStatsOf(server, security);
    const LoadRow row = SummarizeLoad(RunVehicles(count, traversal, base, frame_interval, server, security, run_id),
                                      truth, count, &failures);
    const std::optional<v1::ServerStats> stats_after = ServerStatsOf(server, security);
    const auto& [failed, frames, results, dropped, localized, fused, vio, loc_ms, frame_ms, vio_ms, solve_ms,
                 ates, server_vio_p99, reconnects, reconnected, errors, resumed_from_store, resume_s, ate_before,
                 ate_after] = row;
    auto pct = [](const std::vector<double>& values, double q) {
      return values.empty() ? std::nan("") : Percentile(values, q);
    };
    std::printf("%8zu %8zu | %6zu %7zu %7zu %6.1f | %7.2f %7.2f | %8.2f %8.2f | %7.3f %7.3f %7.3f | %7.2f %7.1f | %7.3f %7.3f\n",
                count, failed, frames, results, dropped,
                results ? 100.0 * localized / results : 0.0, pct(loc_ms, 0.5), pct(loc_ms, 0.99),
                pct(frame_ms, 0.5), pct(frame_ms, 0.99), pct(vio_ms, 0.5), pct(vio_ms, 0.99),
                server_vio_p99, pct(solve_ms, 0.5), vio ? 100.0 * fused / vio : 0.0,
                pct(ates, 0.5), ates.empty() ? std::nan("") : *std::max_element(ates.begin(), ates.end()));
    if (reconnects > 0 || errors > 0) {
      // One line a script can check (deploy/test.sh): the failover of this row.
      std::printf("%8s failover: %zu vehicles reconnected (%zu reconnects, %zu resumed from the store), "
                  "%zu session errors, resume p50 %.3f / max %.3f s, %zu frames without a result, "
                  "fused ATE of reconnected vehicles before %.3f / after %.3f m (median)\n",
                  "", reconnected, reconnects, resumed_from_store, errors, pct(resume_s, 0.5),
                  resume_s.empty() ? std::nan("") : *std::max_element(resume_s.begin(), resume_s.end()),
                  frames - results, pct(ate_before, 0.5), pct(ate_after, 0.5));
    }
    if (stats_before && stats_after && stats_after->session_store().configured()) {
      // The session store's cost in this row: the server's counters before and after it.
      const v1::SessionStoreStats& a = stats_before->session_store();
      const v1::SessionStoreStats& b = stats_after->session_store();
      const double writes = static_cast<double>(b.writes() - a.writes());
      std::printf("%8s session store: %.0f snapshots written (%.2f per frame result), %.0f bytes each, "
                  "write round trip p50 %.3f / p99 %.3f ms, strand encode p50 %.3f / p99 %.3f ms, "
                  "%llu failed, %llu refused\n",
                  "", writes, results ? writes / results : 0.0,
                  writes > 0 ? (b.write_bytes() - a.write_bytes()) / writes : 0.0, b.write_ms_median(),
                  b.write_ms_p99(), b.encode_ms_median(), b.encode_ms_p99(),
                  static_cast<unsigned long long>(b.writes_failed() - a.writes_failed()),
                  static_cast<unsigned long long>(b.writes_refused() - a.writes_refused()));
    }
    std::fflush(stdout);
    const double x = static_cast<double>(count);
    latency.series[0].points.push_back({x, pct(frame_ms, 0.5)});
    latency.series[1].points.push_back({x, pct(frame_ms, 0.99)});
    latency.series[2].points.push_back({x, pct(vio_ms, 0.99)});
    latency.series[3].points.push_back({x, server_vio_p99});
    drops.series[0].points.push_back({x, frames ? 100.0 * dropped / frames : std::nan("")});
  }
  std::printf("frames: sent by all vehicles; results: frame results received; dropped: replaced by a "
              "newer frame while waiting (server); loc%%: localized of results; loc: server "
              "localization ms (p50, p99); frame: client ms from frame sent to its result; vio: "
              "client round trip ms per VIO update, srv99: worst server-side p99 of a session; "
              "solve50: median window solve ms; fused%%: VIO updates answered with a pose; ATE: "
              "fused horizontal RMSE [m] per vehicle against groundtruth_vio.txt (median, max)\n");
  for (const std::string& failure : failures) std::printf("failed session: %s\n", failure.c_str());
  if (!flags.GetString("plot").empty()) {
    char title[512];
    std::snprintf(title, sizeof(title), "rigloc-client load: %s, %gx real time, %zu frames per vehicle",
                  flags.GetString("query").c_str(), speed, num_frames);
    PlotChart(flags.GetString("plot"), title,
              "vehicles at once", /*log_x=*/true, {latency, drops});
    std::printf("wrote %s.png and .svg\n", flags.GetString("plot").c_str());
  }
  return failures.empty() ? 0 : 1;
}

// The flags every command has: the server, the deadline, TLS and the token.
Flags CommandFlags(const std::string& usage) {
  Flags flags(usage);
  flags.AddString("server", "127.0.0.1:50051", "server address host:port");
  flags.AddDouble("timeout", 30, "deadline per call, seconds (a session: its replay time plus this)");
  flags.AddString("tls-ca", "", "TLS: the CA certificate (PEM) that signed the server's (default: plaintext)");
  flags.AddString("tls-cert", "", "mutual TLS: this client's certificate (PEM)");
  flags.AddString("tls-key", "", "mutual TLS: this client's private key (PEM)");
  flags.AddString("token-file", "", "a file holding this client's bearer token (sent over TLS only)");
  flags.AddString("tls-server-name", "",
                  "TLS: the name the server's certificate must carry, when not the --server host "
                  "(e.g. a probe reaching 127.0.0.1)");
  return flags;
}

void AddSiftFlags(Flags& flags) {
  flags.AddInt("max-features", SiftOptions().max_features, "SIFT: most features per image");
  flags.AddInt("max-image-size", SiftOptions().max_image_size,
               "SIFT: larger images are downscaled to this many pixels on their longer side");
}

void AddReplayFlags(Flags& flags) {
  flags.AddRequired("query", "query traversal folder (rig.txt, frames.bin, ...)");
  flags.AddRequired("out-poses", "TUM file for the estimated world_from_rig poses");
  flags.AddRequired("out-stats", "CSV file for per-frame statistics");
  flags.AddInt("max-frames", 0, "replay only the first N frames (0 = all)");
  flags.AddBool("inliers", true, "ask for the inlier matches");
  flags.AddBool("prior", false, "send the traversal's GPS priors (gps.txt) with the frames");
  flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
}

void AddLocalizeFlags(Flags& flags) {
  flags.AddRequired("rig", "rig calibration file (docs/FORMATS.md), the cameras in the images' order");
  flags.AddRequired("images", "comma-separated image files, one per rig camera");
  flags.AddDouble("timestamp", 0, "the frame's timestamp, seconds");
  AddSiftFlags(flags);
  flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
}

void AddSessionFlags(Flags& flags) {
  flags.AddString("query", "", "query traversal folder (rig.txt, frames.bin, vio.txt, gps.txt); or --images");
  flags.AddString("images", "",
                  "instead of --query: a folder of camera images, DIR/CAMERA_NAME/TIMESTAMP.jpg "
                  "(docs/FORMATS.md), SIFT extracted here; needs --rig and --vio");
  flags.AddString("rig", "", "with --images: the rig calibration file (camera names = subfolders)");
  flags.AddString("vio", "", "with --images: the VIO motions (vio.txt format)");
  flags.AddString("gps-file", "", "with --images: GPS fixes (gps.txt format; default none)");
  AddSiftFlags(flags);  // with --images
  flags.AddRequired("out-dir", "folder for fused.tum, localization.tum (each with its _covariance.txt), frames.csv");
  flags.AddString("vehicle", "vehicle-1", "vehicle id of the session");
  flags.AddDouble("speed", 10, "replay speed, times real time (0 = as fast as possible)");
  flags.AddInt("max-frames", 0, "replay only up to the first N frames (0 = all)");
  flags.AddBool("gps", true, "send the traversal's GPS fixes (gps.txt)");
  flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
  flags.AddBool("resume", false, "resume the vehicle's session (open without the rig)");
  flags.AddInt("reconnects", 5,
               "reconnect at most this often when the server drains or goes away, going on "
               "where the replay was (0: never)");
  flags.AddString("region", "",
                  "open in this region (x-rigloc-region metadata for a proxy; default none), or 'auto': "
                  "the region of the first GPS fix (by GetMapInfo's regions); a server that serves "
                  "another region sends the session on to the right one");
  flags.AddInt("detach-after-frames", 0, "end the stream without closing after N frames (0 = close at the end)");
  flags.AddDouble("linger", 0.5, "seconds to wait for the last results before closing");
  flags.AddBool("verbose", false, "print every frame result");
}

void AddReloadFlags(Flags& flags) {
  flags.AddString("map-file", "", "file name in the served map's folder (default: the served file, re-read)");
  flags.AddBool("force", false, "swap in a map in another frame (every session ends)");
}

void AddLoadFlags(Flags& flags) {
  flags.AddRequired("query", "query traversal folder every vehicle replays (rig.txt, frames.bin, vio.txt)");
  flags.AddString("vehicles", "1,4,16", "comma-separated vehicle counts, one run each");
  flags.AddDouble("speed", 1, "replay speed of every vehicle, times real time (> 0)");
  flags.AddInt("max-frames", 20, "frames per vehicle (0 = the whole traversal)");
  flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
  flags.AddDouble("linger", 1, "seconds each vehicle waits for its last results");
  flags.AddString("plot", "", "write latency and drops against the vehicle count to PATH.png and PATH.svg");
  flags.AddString("unary", "",
                  "instead of sessions: comma-separated counts of clients sending Localize calls "
                  "back to back (e.g. 1,4,16,64), one row each");
  flags.AddInt("calls-per-client", 20, "unary mode: Localize calls per client");
}

// Parses a command's flags (the common ones, then its own) and runs it.
int RunCommand(const std::string& usage, void (*add_flags)(Flags&), int (*run)(const Flags&),
               const std::vector<std::string>& args) {
  Flags flags = CommandFlags(usage);
  if (add_flags) add_flags(flags);
  if (!flags.Parse(args)) {
    std::cout << flags.Help();
    return 0;
  }
  RIGLOC_CHECK_INPUT(flags.GetDouble("timeout") > 0, "flag --timeout must be positive");
  return run(flags);
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();  // before any thread starts (core/util/allocator.h)
  rigloc::LogToStderr();
  using namespace rigloc;
  struct Command {
    const char* name;
    const char* usage;  // the command's synopsis, first line of its --help
    const char* description;
    void (*add_flags)(Flags&);
    int (*run)(const Flags&);
  };
  const Command table[] = {
      {"health", "rigloc-client health --server ADDR", "check grpc.health.v1 (exit 0 when SERVING)",
       nullptr, Health},
      {"map-info", "rigloc-client map-info --server ADDR", "print the server's map description",
       nullptr, MapInfo},
      {"stats", "rigloc-client stats --server ADDR", "print the server's counters (JSON)", nullptr,
       ServerStats},
      {"reload", "rigloc-client reload --server ADDR [--map-file NAME] [--force]",
       "swap in a new map (operator; waits for the load)", AddReloadFlags, ReloadMap},
      {"localize",
       "rigloc-client localize --server ADDR --rig RIG --images CAM0.jpg,CAM1.jpg,... [--timestamp T]",
       "one rig frame from camera images (SIFT with OpenCV)", AddLocalizeFlags, LocalizeImages},
      {"replay", "rigloc-client replay --server ADDR --query DIR --out-poses FILE --out-stats FILE",
       "localize every frame of a query traversal", AddReplayFlags, Replay},
      {"session",
       "rigloc-client session --server ADDR --query DIR --out-dir DIR [--vehicle ID] [--speed X]",
       "replay a traversal as a streaming session", AddSessionFlags, Session},
      {"load",
       "rigloc-client load --server ADDR --query DIR [--vehicles 1,4,16] [--speed X] [--max-frames N]",
       "many vehicles' sessions at once, one table row per count", AddLoadFlags, Load},
  };
  CommandSet commands("rigloc-client",
                      "rigloc-client COMMAND [flags]   (rigloc-client COMMAND --help for its flags)");
  for (const Command& command : table)
    commands.Add(command.name, command.description, [command](const std::vector<std::string>& args) {
      return RunCommand(command.usage, command.add_flags, command.run, args);
    });
  const std::vector<std::string> args(argv + 1, argv + argc);
  return RunReportingInputErrors("rigloc-client", [&] { return commands.Dispatch(args); });
}

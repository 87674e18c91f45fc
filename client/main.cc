// rigloc-client: a vehicle-side client for rigloc-server.
//   health    grpc.health.v1 check
//   map-info  describe the server's map
//   replay    stream a query traversal frame by frame and write the poses (TUM) and statistics
//   session   replay a traversal as a vehicle's streaming session: frames, VIO and GPS in time
//             order; write fused and localization poses, per-frame statistics, VIO latencies
#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <thread>

#include <cstdio>
#include <iostream>

#include "core/eval/evaluation.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/progress.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "proto/convert.h"
#include "rigloc/v1/rigloc.grpc.pb.h"

namespace rigloc {
namespace {

constexpr const char* kUsage =
    "rigloc-client COMMAND [flags]\n"
    "commands:\n"
    "  health    --server ADDR                 check grpc.health.v1 (exit 0 when SERVING)\n"
    "  map-info  --server ADDR                 print the server's map description\n"
    "  replay    --server ADDR --query DIR --out-poses FILE --out-stats FILE\n"
    "                                          localize every frame of a query traversal\n"
    "  session   --server ADDR --query DIR --out-dir DIR [--vehicle ID] [--speed X]\n"
    "                                          replay a traversal as a streaming session";

std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address) {
  grpc::ChannelArguments arguments;
  arguments.SetMaxReceiveMessageSize(64 << 20);
  arguments.SetMaxSendMessageSize(64 << 20);
  return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), arguments);
}

std::chrono::system_clock::time_point Deadline(double seconds) {
  return std::chrono::system_clock::now() +
         std::chrono::milliseconds(static_cast<long>(seconds * 1000));
}

[[noreturn]] void FailRpc(const std::string& what, const grpc::Status& status) {
  ThrowInputError(what, " failed: ", status.error_message(), " (gRPC code ",
                  static_cast<int>(status.error_code()), ")");
}

int Health(const Flags& flags) {
  auto stub = grpc::health::v1::Health::NewStub(MakeChannel(flags.GetString("server")));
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

int MapInfo(const Flags& flags) {
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server")));
  grpc::ClientContext context;
  context.set_deadline(Deadline(flags.GetDouble("timeout")));
  v1::MapInfo info;
  const grpc::Status status = stub->GetMapInfo(&context, v1::GetMapInfoRequest(), &info);
  if (!status.ok()) FailRpc("GetMapInfo", status);
  std::cout << "map          " << info.map_path() << " (format v" << info.map_file_version()
            << ")\n"
            << "points       " << info.num_points() << "\n"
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

v1::LocalizationMode ModeFlag(const std::string& mode) {
  if (mode.empty()) return v1::LOCALIZATION_MODE_UNSPECIFIED;
  if (mode == "rig") return v1::LOCALIZATION_MODE_RIG;
  if (mode == "exhaustive") return v1::LOCALIZATION_MODE_EXHAUSTIVE;
  if (mode == "active-search-gc") return v1::LOCALIZATION_MODE_ACTIVE_SEARCH_GC;
  if (mode == "active-search-mono") return v1::LOCALIZATION_MODE_ACTIVE_SEARCH_MONO;
  ThrowInputError("flag --mode: '", mode, "' is not a known mode");
}

int Replay(const Flags& flags) {
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server")));
  v1::LocalizeRequest request;
  ToProto(traversal.rig, request.mutable_rig());
  request.mutable_options()->set_return_inliers(flags.GetBool("inliers"));
  request.mutable_options()->set_mode(ModeFlag(flags.GetString("mode")));
  const long long max_frames = flags.GetInt("max-frames");
  const size_t num_frames =
      max_frames > 0 ? std::min<size_t>(traversal.frames.size(), max_frames) : traversal.frames.size();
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

// Replays a traversal as one vehicle's session: per VIO motion (in time order) first the GPS
// fixes and then the frames up to its end time, paced at --speed times real time (0: as fast as
// possible). A reader thread collects the responses.
int Session(const Flags& flags) {
  const double speed = flags.GetDouble("speed");
  RIGLOC_CHECK_INPUT(speed >= 0 && std::isfinite(speed), "flag --speed must be >= 0");
  const long long detach_after = flags.GetInt("detach-after-frames");
  RIGLOC_CHECK_INPUT(detach_after >= 0 && flags.GetInt("max-frames") >= 0,
                     "flags --detach-after-frames and --max-frames must be >= 0");
  RIGLOC_CHECK_INPUT(flags.GetDouble("linger") >= 0 && flags.GetDouble("linger") <= 60,
                     "flag --linger must be within 0..60 seconds");
  const QueryTraversal traversal = ReadQueryTraversal(flags.GetString("query"));
  RIGLOC_CHECK_INPUT(!traversal.vio.empty(), flags.GetString("query"),
                     ": a session replay needs VIO motions (vio.txt)");
  const bool verbose = flags.GetBool("verbose");
  const std::filesystem::path out_dir = flags.GetString("out-dir");
  std::filesystem::create_directories(out_dir);

  auto stub = v1::Localization::NewStub(MakeChannel(flags.GetString("server")));
  grpc::ClientContext context;
  auto stream = stub->Session(&context);

  std::mutex mutex;
  std::map<double, std::chrono::steady_clock::time_point> vio_sent;
  std::vector<double> vio_latency_ms;
  std::vector<StampedPose> fused, localizations;
  std::vector<FrameStats> frame_stats;
  std::map<std::string, size_t> decisions;
  size_t gps_poses = 0, errors = 0;
  v1::SessionResponse closed;
  bool opened = false, resumed = false;
  std::thread reader([&] {
    v1::SessionResponse response;
    while (stream->Read(&response)) {
      const auto now = std::chrono::steady_clock::now();
      std::lock_guard<std::mutex> lock(mutex);
      switch (response.message_case()) {
        case v1::SessionResponse::kOpened:
          opened = true;
          resumed = response.opened().resumed();
          break;
        case v1::SessionResponse::kFused: {
          const auto& pose = response.fused();
          auto it = vio_sent.find(pose.timestamp());
          if (it != vio_sent.end()) {
            vio_latency_ms.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
            vio_sent.erase(it);
          }
          if (pose.source() == v1::POSE_SOURCE_FUSED)
            fused.push_back({pose.timestamp(), FromProto(pose.world_from_rig(), "fused")});
          if (pose.source() == v1::POSE_SOURCE_GPS) ++gps_poses;
          break;
        }
        case v1::SessionResponse::kFrame: {
          const auto& frame = response.frame();
          const auto& localization = frame.localization();
          FrameStats stats;
          stats.timestamp = localization.timestamp();
          stats.status = v1::LocalizationStatus_Name(localization.status());
          stats.runtime_ms = localization.stats().time_total_ms();
          stats.num_features = localization.stats().num_features();
          stats.num_matches = localization.stats().num_matches();
          stats.num_inliers = localization.stats().num_inliers();
          frame_stats.push_back(stats);
          ++decisions[v1::FusionDecision_Name(frame.fusion())];
          if (verbose)
            std::fprintf(stderr, "frame t=%.3f: %s (%s), prior %s, fusion %s, deviation %.2f m %.2f deg\n",
                         localization.timestamp(),
                         v1::LocalizationStatus_Name(localization.status()).c_str() + 20,
                         localization.reason().c_str(),
                         v1::PriorSource_Name(frame.prior()).c_str() + 13,
                         v1::FusionDecision_Name(frame.fusion()).c_str() + 16,
                         frame.position_deviation_m(), frame.rotation_deviation_deg());
          if (localization.status() == v1::LOCALIZATION_STATUS_LOCALIZED)
            localizations.push_back({localization.timestamp(),
                                     FromProto(localization.world_from_rig(), "localization")});
          break;
        }
        case v1::SessionResponse::kError:
          ++errors;
          std::cerr << "rigloc-client: session error: " << response.error().message() << "\n";
          break;
        case v1::SessionResponse::kClosed:
          closed = response;
          break;
        default:
          break;
      }
    }
  });

  v1::SessionRequest request;
  auto* open = request.mutable_open();
  open->set_vehicle_id(flags.GetString("vehicle"));
  if (!flags.GetBool("resume")) ToProto(traversal.rig, open->mutable_rig());
  open->mutable_options()->set_mode(ModeFlag(flags.GetString("mode")));
  bool ok = stream->Write(request);

  const long long max_frames = flags.GetInt("max-frames");
  const size_t num_frames =
      max_frames > 0 ? std::min<size_t>(traversal.frames.size(), max_frames) : traversal.frames.size();
  const double t0 = traversal.vio.front().timestamp_prev;
  const double t_end = num_frames > 0 ? traversal.frames[num_frames - 1].timestamp + 1e-9 : t0;
  const auto start = std::chrono::steady_clock::now();
  size_t next_frame = 0, next_gps = 0, frames_sent = 0, vio_sent_count = 0;
  Progress progress("session " + flags.GetString("vehicle") + " " + flags.GetString("query"),
                    num_frames);
  for (size_t k = 0; ok && k < traversal.vio.size(); ++k) {
    const VioMotion& motion = traversal.vio[k];
    if (motion.timestamp_curr > t_end + 1.0) break;  // a second of VIO beyond the last frame
    if (speed > 0)
      std::this_thread::sleep_until(
          start + std::chrono::microseconds(static_cast<long long>((motion.timestamp_curr - t0) / speed * 1e6)));
    while (flags.GetBool("gps") && next_gps < traversal.gps.size() &&
           traversal.gps[next_gps].timestamp <= motion.timestamp_curr + 1e-9) {
      const GpsPrior& gps = traversal.gps[next_gps++];
      request.Clear();
      request.mutable_gps()->set_timestamp(gps.timestamp);
      ToProto(gps, request.mutable_gps()->mutable_prior());
      ok = ok && stream->Write(request);
    }
    request.Clear();
    ToProto(motion, request.mutable_vio());
    {
      std::lock_guard<std::mutex> lock(mutex);
      vio_sent[motion.timestamp_curr] = std::chrono::steady_clock::now();
    }
    ok = ok && stream->Write(request);
    ++vio_sent_count;
    while (next_frame < num_frames &&
           traversal.frames[next_frame].timestamp <= motion.timestamp_curr + 1e-9) {
      request.Clear();
      ToProto(traversal.frames[next_frame++], request.mutable_frame());
      ok = ok && stream->Write(request);
      ++frames_sent;
      progress.Update(frames_sent);
    }
    if (detach_after > 0 && frames_sent >= static_cast<size_t>(detach_after)) break;
  }
  progress.Done();
  // Let the last localizations come back before closing.
  std::this_thread::sleep_for(std::chrono::milliseconds(static_cast<int>(flags.GetDouble("linger") * 1000)));
  const bool detach = detach_after > 0;
  if (ok && !detach) {
    request.Clear();
    request.mutable_close();
    stream->Write(request);
  }
  stream->WritesDone();
  reader.join();
  const grpc::Status status = stream->Finish();
  if (!status.ok()) FailRpc("Session", status);
  RIGLOC_CHECK_INPUT(opened, "Session: the server did not open the session");

  std::lock_guard<std::mutex> lock(mutex);
  WriteTumFile((out_dir / "fused.tum").string(), fused);
  WriteTumFile((out_dir / "localization.tum").string(), localizations);
  WriteFrameStatsCsv((out_dir / "frames.csv").string(), frame_stats);
  {
    std::ofstream latency((out_dir / "vio_latency_ms.txt").string());
    for (double ms : vio_latency_ms) latency << ms << "\n";
  }
  const auto& stats = closed.closed().stats();
  std::printf("session %s (%s): sent %zu frames, %zu VIO motions; %zu frame results, %zu fused "
              "poses (+%zu from GPS), %zu errors\n",
              flags.GetString("vehicle").c_str(), resumed ? "resumed" : "new", frames_sent,
              vio_sent_count, frame_stats.size(), fused.size(), gps_poses, errors);
  std::printf("fusion:");
  for (const auto& [name, count] : decisions) std::printf(" %s %zu", name.c_str() + 16, count);
  std::printf("\n");
  if (closed.has_closed())
    std::printf("server: %s; %llu dropped frames, window solve median %.2f ms, VIO update "
                "median %.3f ms, p99 %.3f ms\n",
                closed.closed().reason().c_str(),
                static_cast<unsigned long long>(stats.frames_dropped()),
                stats.window_solve_ms_median(), stats.vio_update_ms_median(),
                stats.vio_update_ms_p99());
  if (!vio_latency_ms.empty())
    std::printf("VIO update round trip: median %.3f ms, p99 %.3f ms (%zu updates)\n",
                Percentile(vio_latency_ms, 0.5), Percentile(vio_latency_ms, 0.99),
                vio_latency_ms.size());
  std::printf("wrote %s/{fused.tum,localization.tum,frames.csv,vio_latency_ms.txt}\n",
              out_dir.c_str());
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  using namespace rigloc;
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h") {
    std::cout << kUsage << "\n";
    return argc < 2 ? 2 : 0;
  }
  const std::string command = argv[1];
  Flags flags(kUsage);
  flags.AddString("server", "127.0.0.1:50051", "server address host:port");
  flags.AddDouble("timeout", 30, "deadline per call, seconds");
  if (command == "replay") {
    flags.AddRequired("query", "query traversal folder (rig.txt, frames.bin, ...)");
    flags.AddRequired("out-poses", "TUM file for the estimated world_from_rig poses");
    flags.AddRequired("out-stats", "CSV file for per-frame statistics");
    flags.AddInt("max-frames", 0, "replay only the first N frames (0 = all)");
    flags.AddBool("inliers", true, "ask for the inlier matches");
    flags.AddBool("prior", false, "send the traversal's GPS priors (gps.txt) with the frames");
    flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
  }
  if (command == "session") {
    flags.AddRequired("query", "query traversal folder (rig.txt, frames.bin, vio.txt, gps.txt)");
    flags.AddRequired("out-dir", "folder for fused.tum, localization.tum, frames.csv");
    flags.AddString("vehicle", "vehicle-1", "vehicle id of the session");
    flags.AddDouble("speed", 10, "replay speed, times real time (0 = as fast as possible)");
    flags.AddInt("max-frames", 0, "replay only up to the first N frames (0 = all)");
    flags.AddBool("gps", true, "send the traversal's GPS fixes (gps.txt)");
    flags.AddString("mode", "", "rig, exhaustive, active-search-gc, active-search-mono (default: server's)");
    flags.AddBool("resume", false, "resume the vehicle's session (open without the rig)");
    flags.AddInt("detach-after-frames", 0, "end the stream without closing after N frames (0 = close at the end)");
    flags.AddDouble("linger", 0.5, "seconds to wait for the last results before closing");
    flags.AddBool("verbose", false, "print every frame result");
  }
  return RunReportingInputErrors("rigloc-client", [&]() -> int {
    if (command != "health" && command != "map-info" && command != "replay" && command != "session")
      ThrowInputError("unknown command '", command, "' (health, map-info, replay, session)");
    if (!flags.Parse(std::vector<std::string>(argv + 2, argv + argc))) {
      std::cout << flags.Help();
      return 0;
    }
    RIGLOC_CHECK_INPUT(flags.GetDouble("timeout") > 0, "flag --timeout must be positive");
    if (command == "health") return Health(flags);
    if (command == "map-info") return MapInfo(flags);
    if (command == "session") return Session(flags);
    return Replay(flags);
  });
}

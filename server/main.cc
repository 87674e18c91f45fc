// rigloc-server: loads a map once and serves rigloc.v1.Localization, grpc.health.v1 and server
// reflection (for grpcurl) on one address.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <iostream>
#include <thread>

#include "core/io/binary_io.h"
#include "core/map/map_file.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/timer.h"
#include "core/util/logging.h"
#include "grpc/health/v1/health.pb.h"
#include "server/localization_service.h"

namespace {
std::atomic<bool> g_stop{false};
void OnSignal(int) { g_stop = true; }
}  // namespace

int main(int argc, char** argv) {
  rigloc::LogToStderr();
  using namespace rigloc;
  Flags flags(
      "rigloc-server --map FILE [--listen ADDR]\n"
      "Serves rigloc.v1.Localization over gRPC for the map in FILE (built by 'rigloc map build').");
  flags.AddRequired("map", "map file (.rlm) to load");
  flags.AddString("listen", "127.0.0.1:50051", "address to listen on, host:port");
  flags.AddInt("threads", 4, "maximum number of request threads");
  flags.AddInt("max-features-per-camera", 20000, "reject frames with more keypoints per camera");
  flags.AddInt("max-message-mb", 64, "largest request accepted, MiB");
  flags.AddDouble("inlier-threshold-px", 4.0, "RANSAC inlier threshold in pixels");
  flags.AddDouble("ratio", 0.7, "2D-3D ratio test threshold");
  flags.AddString("mode", "rig",
                  "default mode: rig, exhaustive, active-search-gc or active-search-mono");
  flags.AddBool("pose-thread", false,
                "rig mode: pose estimation on its own thread, concurrently with matching");
  flags.AddInt("word-threads", 2,
               "threads assigning one frame's features to words (a process-wide pool)");
  flags.AddString("log-level", "info", "trace, debug, info, warn, error");
  flags.AddBool("guided-refinement", false,
                "after a pose is accepted, match all features near their rays and refine on them");
  flags.AddString("port-file", "", "write the bound port here once serving (for --listen host:0)");
  flags.AddDouble("session-idle-timeout", 30, "seconds without a message before a session expires");
  flags.AddInt("session-threads", 2, "localization workers shared by all sessions");
  flags.AddInt("max-sessions", 1000, "sessions held at once");
  flags.AddInt("session-worker-nice", 0,
               "nice value of the localization workers, 0-19 (> 0: VIO answers go first, "
               "workers starve under competing load)");
  flags.AddInt("fusion-window", 10, "sliding-window nodes per session");
  return RunReportingInputErrors("rigloc-server", [&]() -> int {
    if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
      std::cout << flags.Help();
      return 0;
    }
    const std::string level = flags.GetString("log-level");
    RIGLOC_CHECK_INPUT(level == "trace" || level == "debug" || level == "info" || level == "warn" ||
                           level == "error",
                       "flag --log-level: '", level, "' is not trace, debug, info, warn or error");
    spdlog::set_level(spdlog::level::from_str(level));
    RIGLOC_CHECK_INPUT(flags.GetInt("threads") >= 1, "flag --threads must be >= 1");
    RIGLOC_CHECK_INPUT(flags.GetInt("max-features-per-camera") >= 1,
                       "flag --max-features-per-camera must be >= 1");
    RIGLOC_CHECK_INPUT(flags.GetInt("max-message-mb") >= 1 && flags.GetInt("max-message-mb") <= 1024,
                       "flag --max-message-mb must be within 1..1024");

    ServiceOptions options;
    options.map_path = flags.GetString("map");
    options.max_features_per_camera = static_cast<size_t>(flags.GetInt("max-features-per-camera"));
    options.localizer.max_reprojection_error_px = flags.GetDouble("inlier-threshold-px");
    options.localizer.matching.ratio_2d3d = flags.GetDouble("ratio");
    options.localizer.active_search.ratio_2d3d = flags.GetDouble("ratio");
    options.localizer.mode = ModeFromName(flags.GetString("mode"));
    options.localizer.guided_refinement = flags.GetBool("guided-refinement");
    options.localizer.word_threads = static_cast<int>(flags.GetInt("word-threads"));
    options.localizer.parallel = flags.GetBool("pose-thread");
    std::string error;
    RIGLOC_CHECK_INPUT(options.localizer.IsValid(&error), "localizer options: ", error);
    RIGLOC_CHECK_INPUT(flags.GetInt("max-sessions") >= 1, "flag --max-sessions must be >= 1");
    options.sessions.idle_timeout_s = flags.GetDouble("session-idle-timeout");
    options.sessions.threads = static_cast<int>(flags.GetInt("session-threads"));
    options.sessions.max_sessions = static_cast<size_t>(flags.GetInt("max-sessions"));
    RIGLOC_CHECK_INPUT(flags.GetInt("session-worker-nice") >= 0 && flags.GetInt("session-worker-nice") <= 19,
                       "flag --session-worker-nice must be within 0-19, got ", flags.GetInt("session-worker-nice"));
    options.sessions.worker_nice = static_cast<int>(flags.GetInt("session-worker-nice"));
    options.sessions.fusion.window.window_size = static_cast<int>(flags.GetInt("fusion-window"));
    RIGLOC_CHECK_INPUT(options.sessions.IsValid(&error), "session options: ", error);

    Timer timer;
    auto map = std::make_shared<const Map>(ReadMapFile(options.map_path));
    spdlog::info("loaded map {}: {} points, {} words, {} entries in {:.0f} ms", options.map_path,
                 map->num_points(), map->num_words(), map->num_entries(), timer.ElapsedMs());
    timer.Restart();
    LocalizationService service(map, options);
    spdlog::info("map index (co-visible neighbours) built in {:.0f} ms", timer.ElapsedMs());

    grpc::EnableDefaultHealthCheckService(true);
    // gRPC's built-in health service encodes its messages itself and registers no descriptors,
    // so reflection listed grpc.health.v1.Health but could not describe it (grpcurl's describe
    // and invoke failed). Referencing the generated health.proto links it into the pool.
    RIGLOC_ASSERT(grpc::health::v1::HealthCheckRequest::descriptor() != nullptr);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort(flags.GetString("listen"), grpc::InsecureServerCredentials(), &port);
    builder.RegisterService(&service);
    builder.SetMaxReceiveMessageSize(static_cast<int>(flags.GetInt("max-message-mb") << 20));
    grpc::ResourceQuota quota("rigloc");
    quota.SetMaxThreads(static_cast<int>(flags.GetInt("threads")) + 2);
    builder.SetResourceQuota(quota);
    std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
    RIGLOC_CHECK_INPUT(server != nullptr && port != 0, "cannot listen on ",
                       flags.GetString("listen"), " (address in use or invalid)");
    server->GetHealthCheckService()->SetServingStatus(true);
    spdlog::info("rigloc-server listening on {} (port {})", flags.GetString("listen"), port);
    if (!flags.GetString("port-file").empty())
      WriteFileAtomically(flags.GetString("port-file"), std::to_string(port) + "\n");

    std::signal(SIGINT, OnSignal);
    std::signal(SIGTERM, OnSignal);
    while (!g_stop) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    spdlog::info("shutting down");
    server->GetHealthCheckService()->SetServingStatus(false);
    server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(5));
    return 0;
  });
}

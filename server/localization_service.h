// The rigloc.v1.Localization gRPC service over one in-memory map. Requests are validated field by
// field; bad input is answered with INVALID_ARGUMENT naming the field, and never disturbs other
// requests. Localize is stateless per request, so requests run concurrently on the server's
// threads against the shared, read-only map. Session streams use gRPC's callback API (no thread
// per stream): messages go to the SessionManager, responses leave through a bounded per-stream
// queue with one write in flight.
#pragma once

#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <vector>
#include <optional>
#include <string>

#include "core/localizer/localizer.h"
#include "core/map/map.h"
#include "rigloc/v1/rigloc.grpc.pb.h"
#include "server/session_manager.h"

namespace rigloc {

struct ServiceOptions {
  LocalizerOptions localizer;
  size_t max_features_per_camera = 20000;
  std::string map_path;
  SessionOptions sessions;
  // Responses queued per session stream before fused poses are dropped (a client not reading).
  size_t max_queued_responses = 4096;
};

class LocalizationService final
    : public v1::Localization::WithCallbackMethod_Session<v1::Localization::Service> {
 public:
  LocalizationService(std::shared_ptr<const Map> map, ServiceOptions options);

  grpc::Status GetMapInfo(grpc::ServerContext* context, const v1::GetMapInfoRequest* request,
                          v1::MapInfo* response) override;
  grpc::Status Localize(grpc::ServerContext* context, const v1::LocalizeRequest* request,
                        v1::LocalizeResponse* response) override;
  grpc::ServerBidiReactor<v1::SessionRequest, v1::SessionResponse>* Session(
      grpc::CallbackServerContext* context) override;
  grpc::Status GetServerStats(grpc::ServerContext* context, const v1::GetServerStatsRequest* request,
                              v1::ServerStats* response) override;

  SessionManager& sessions() { return *sessions_; }

 private:
  std::shared_ptr<const Map> map_;
  ServiceOptions options_;
  Localizer localizer_;
  v1::MapInfo map_info_;
  std::optional<Geodetic> geodetic_origin_;
  std::unique_ptr<SessionManager> sessions_;

  // Unary Localize counters and the last 10000 localization times (GetServerStats).
  const std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
  std::atomic<uint64_t> localize_requests_{0}, localize_invalid_{0}, localize_localized_{0};
  std::mutex localize_ms_mutex_;
  std::vector<double> localize_ms_;
};

}  // namespace rigloc

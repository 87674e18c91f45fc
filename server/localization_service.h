// The rigloc.v1.Localization gRPC service over one in-memory map, on gRPC's callback API with
// raw messages: every request is parsed here, so a malformed protobuf is answered
// INVALID_ARGUMENT with a message naming it (not gRPC's bare INTERNAL), and requests are
// validated field by field (INVALID_ARGUMENT naming the field). No gRPC thread runs a
// localization: unary Localize calls go to a pool of `threads` workers behind a bounded queue
// (RESOURCE_EXHAUSTED with a retry hint when it is full; a call whose client has gone by the
// time a worker takes it is not localized); sessions run on the SessionRegistry's strands.
// GetMapInfo and GetServerStats are answered at once on the callback thread.
#pragma once

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "core/localizer/localizer.h"
#include "core/map/map.h"
#include "core/util/executor.h"
#include "rigloc/v1/rigloc.grpc.pb.h"
#include "server/credentials.h"
#include "server/session_registry.h"

namespace rigloc {

struct ServiceOptions {
  LocalizerOptions localizer;
  size_t max_features_per_camera = 20000;
  std::string map_path;
  SessionOptions sessions;
  // Responses queued per session stream before fused poses are dropped (a client not reading).
  size_t max_queued_responses = 4096;
  // Unary Localize: workers, and calls waiting for one before RESOURCE_EXHAUSTED.
  int threads = 4;
  size_t max_queued_requests = 256;
  // Bytes of Localize requests queued or being localized at once; beyond it RESOURCE_EXHAUSTED
  // (a few huge requests must not take the memory every other client needs).
  size_t max_inflight_bytes = size_t{512} << 20;
  // Who may call what (server/credentials.h); null: every call is let in.
  std::shared_ptr<const Authenticator> authenticator;
};

using LocalizationServiceBase = v1::Localization::WithRawCallbackMethod_GetMapInfo<
    v1::Localization::WithRawCallbackMethod_Localize<v1::Localization::WithRawCallbackMethod_Session<
        v1::Localization::WithRawCallbackMethod_GetServerStats<v1::Localization::Service>>>>;

class LocalizationService final : public LocalizationServiceBase {
 public:
  // Throws InputError for invalid options.
  LocalizationService(std::shared_ptr<const Map> map, ServiceOptions options);
  ~LocalizationService() override;

  grpc::ServerUnaryReactor* GetMapInfo(grpc::CallbackServerContext* context,
                                       const grpc::ByteBuffer* request,
                                       grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Localize(grpc::CallbackServerContext* context,
                                     const grpc::ByteBuffer* request,
                                     grpc::ByteBuffer* response) override;
  grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>* Session(
      grpc::CallbackServerContext* context) override;
  grpc::ServerUnaryReactor* GetServerStats(grpc::CallbackServerContext* context,
                                           const grpc::ByteBuffer* request,
                                           grpc::ByteBuffer* response) override;

  SessionRegistry& sessions() { return *sessions_; }
  // Shutdown, step 1: no new sessions, open ones told to reconnect after their frames in flight.
  void StartDrain() { sessions_->StartDrain(); }
  // Step 2 (after the server's Shutdown, which cancels the calls still open at its deadline):
  // the workers finish what is queued (a cancelled call is answered without localizing) and
  // stop.
  void StopWorkers();

 private:
  // Authenticates a call (docs/API.md, "Credentials"): OK with its credential, or the status
  // to finish it with (UNAUTHENTICATED; PERMISSION_DENIED for an operator RPC without the role).
  grpc::Status Authorize(grpc::CallbackServerContext* context, const char* rpc, bool operator_rpc,
                         Credential* credential);
  void RunLocalize(grpc::CallbackServerContext* context, grpc::ServerUnaryReactor* reactor,
                   const v1::LocalizeRequest& request, grpc::ByteBuffer* response);

  std::shared_ptr<const Map> map_;
  ServiceOptions options_;
  Localizer localizer_;
  v1::MapInfo map_info_;
  std::optional<Geodetic> geodetic_origin_;
  std::unique_ptr<SessionRegistry> sessions_;
  WorkerPool unary_pool_;

  // Unary Localize counters and the last 10000 localization times (GetServerStats).
  const std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
  std::atomic<uint64_t> localize_requests_{0}, localize_invalid_{0}, localize_localized_{0},
      localize_refused_{0};
  std::mutex localize_ms_mutex_;  // guards localize_ms_
  std::vector<double> localize_ms_;
  RateLimiter invalid_log_;
  RateLimiter auth_log_;
  std::atomic<uint64_t> unauthenticated_{0}, permission_denied_{0};
  std::atomic<size_t> inflight_bytes_{0};
};

}  // namespace rigloc

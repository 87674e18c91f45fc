// The rigloc.v1.Localization gRPC service over one in-memory map, on gRPC's callback API with
// raw messages: every request is parsed here, so a malformed protobuf is answered
// INVALID_ARGUMENT with a message naming it (not gRPC's bare INTERNAL), and requests are
// validated field by field (INVALID_ARGUMENT naming the field). No gRPC thread runs a
// localization: unary Localize calls go to a pool of `threads` workers behind a bounded queue
// (RESOURCE_EXHAUSTED with a retry hint when it is full; a call whose client has gone by the
// time a worker takes it is not localized); sessions run on the SessionRegistry's strands.
// GetMapInfo and GetServerStats are answered at once on the callback thread; ReloadMap loads
// on a thread of its own and swaps the map in (server/map_store.h).
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <thread>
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
#include "server/map_store.h"
#include "server/metrics.h"
#include "server/session_registry.h"

namespace rigloc {

struct ServiceOptions {
  LocalizerOptions localizer;
  size_t max_features_per_camera = 20000;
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
  // Sessions' snapshots and leases in Redis (server/session_store.h); null: in memory only.
  std::shared_ptr<SessionStore> store;
  // The region of the tile directory served (--region; not enabled: all of it); a reload keeps it.
  Region region;
  // When a tile directory's tiles are read at start (--tile-loading). A reload reads every tile
  // before it swaps the map in, so that a directory with a bad tile is refused and the served
  // map stays.
  TileLoading tile_loading = TileLoading::kAtStart;
};

using LocalizationServiceBase = v1::Localization::WithRawCallbackMethod_GetMapInfo<
    v1::Localization::WithRawCallbackMethod_Localize<v1::Localization::WithRawCallbackMethod_Session<
        v1::Localization::WithRawCallbackMethod_GetServerStats<
            v1::Localization::WithRawCallbackMethod_ReloadMap<v1::Localization::Service>>>>>;

class LocalizationService final : public LocalizationServiceBase {
 public:
  // Throws InputError for invalid options.
  LocalizationService(std::shared_ptr<const ServedMap> map, ServiceOptions options);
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
  grpc::ServerUnaryReactor* ReloadMap(grpc::CallbackServerContext* context,
                                      const grpc::ByteBuffer* request,
                                      grpc::ByteBuffer* response) override;

  // Starts a reload (what ReloadMap and SIGHUP do): checks the request, then loads on the
  // reload thread and calls `done` there with the outcome (the old map serves until the swap).
  // A non-OK status returned here (a reload in progress, a bad file name, stopping) means
  // nothing started and `done` is not called. With `skip_unchanged`, a file whose size and
  // modification time are those of the served map is not reloaded (done gets OK, generation
  // unchanged).
  using ReloadDone = std::function<void(const grpc::Status&, const v1::ReloadMapResponse&)>;
  grpc::Status StartReload(const v1::ReloadMapRequest& request, bool skip_unchanged, ReloadDone done);
  std::shared_ptr<const ServedMap> current_map() const { return maps_.Current(); }
  // Whether unary calls are being refused for lack of room (health turns NOT_SERVING): a
  // refusal within the last second and the queue or byte budget still over 3/4 full.
  bool Saturated() const;

  SessionRegistry& sessions() { return *sessions_; }
  ServerMetrics& metrics() { return *metrics_; }
  SessionStore* store() const { return store_.get(); }
  // Localizes a synthetic frame once on every worker (ServedMap::WarmUp), so that the first
  // requests do not pay for cold threads; the server calls it before it reports SERVING.
  void WarmUpWorkers();
  // What GetServerStats answers (and the metrics' state part).
  v1::ServerStats CollectStats() const;
  // Shutdown, step 1: no new sessions, open ones told to reconnect after their frames in flight.
  void StartDrain() { sessions_->StartDrain(); }
  // Calls of this service not yet done (unary calls until their answer is sent, session
  // streams until their reactor's OnDone). At 0 during a shutdown nothing of the service's is
  // left to finish: what still holds the gRPC server is connections without calls, health
  // watches and reflection streams, which the drain then cancels instead of waiting for its
  // deadline.
  int64_t live_calls() const { return live_calls_; }
  // Step 2 (after the server's Shutdown, which cancels the calls still open at its deadline):
  // the workers finish what is queued (a cancelled call is answered without localizing) and
  // stop.
  void StopWorkers();

 private:
  // Authenticates a call (docs/API.md, "Credentials"): OK with its credential, or the status
  // to finish it with (UNAUTHENTICATED; PERMISSION_DENIED for an operator RPC without the role).
  grpc::Status Authorize(grpc::CallbackServerContext* context, const char* rpc, bool operator_rpc,
                         Credential* credential);
  // Authenticates a unary call and parses its request: false, the call answered, when either
  // fails.
  template <typename Request>
  bool Admit(grpc::CallbackServerContext* context, grpc::ServerUnaryReactor* reactor, const char* rpc,
             bool operator_rpc, const grpc::ByteBuffer* bytes, Request* request, Credential* credential);
  void RunLocalize(grpc::CallbackServerContext* context, grpc::ServerUnaryReactor* reactor,
                   const v1::LocalizeRequest& request, grpc::ByteBuffer* response);
  void Reload(const std::string& path, bool force, ReloadDone done);  // on reload_thread_
  void CountRefused();
  // The reactor of a unary call, counted in live_calls_ until it is done.
  grpc::ServerUnaryReactor* NewUnaryReactor();
  // Finishes a unary call and counts it (rigloc_rpc_calls_total).
  void Answer(grpc::ServerUnaryReactor* reactor, const char* rpc, const grpc::Status& status);

  ServiceOptions options_;
  MapStore maps_;
  std::unique_ptr<ServerMetrics> metrics_;
  std::shared_ptr<SessionStore> store_;  // outlives sessions_ (it flushes their last snapshots)
  std::unique_ptr<SessionRegistry> sessions_;
  WorkerPool unary_pool_;

  // Unary Localize counters and the last 10000 localization times (GetServerStats).
  const std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
  std::atomic<uint64_t> localize_requests_{0}, localize_invalid_{0}, localize_localized_{0},
      localize_refused_{0};
  mutable std::mutex localize_ms_mutex_;  // guards localize_ms_
  std::vector<double> localize_ms_;
  RateLimiter invalid_log_;
  RateLimiter auth_log_;
  std::atomic<uint64_t> unauthenticated_{0}, permission_denied_{0};
  std::atomic<size_t> inflight_bytes_{0};
  std::atomic<uint64_t> inflight_calls_{0};
  std::atomic<int64_t> last_refusal_ns_{0};  // steady clock; 0: never
  std::atomic<int64_t> live_calls_{0};       // see live_calls()

  std::mutex reload_mutex_;  // guards reloading_, reload_thread_, stopping_
  bool reloading_ = false, stopping_ = false;
  std::thread reload_thread_;
  std::atomic<uint64_t> reloads_failed_{0};
};

}  // namespace rigloc

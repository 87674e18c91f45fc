#include "server/localization_service.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <cmath>
#include <sstream>

#include "core/util/statistics.h"
#include "core/map/map_file.h"
#include "core/util/strings.h"
#include "core/util/timer.h"
#include "proto/convert.h"
#include "proto/service_convert.h"
#include "server/session_stream.h"

namespace rigloc {
namespace {

// Parses a raw request; false for bytes that are not a valid `Message`.
template <typename Message>
bool ParseRequest(const grpc::ByteBuffer* bytes, Message* message) {
  grpc::ByteBuffer copy(*bytes);  // shares the slices; Deserialize consumes its buffer
  return grpc::SerializationTraits<Message>::Deserialize(&copy, message).ok();
}

template <typename Message>
void WriteResponse(const Message& message, grpc::ByteBuffer* bytes) {
  bool own_buffer = false;
  const grpc::Status status = grpc::SerializationTraits<Message>::Serialize(message, bytes, &own_buffer);
  RIGLOC_ASSERT(status.ok());
}

template <typename Message>
grpc::Status NotParsed() {
  return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                      "the request is not a valid " + Message::descriptor()->full_name() +
                          " (protobuf parse failed)");
}

}  // namespace

LocalizationService::LocalizationService(std::shared_ptr<const ServedMap> map, ServiceOptions options)
    : options_(std::move(options)),
      maps_(std::move(map)),
      unary_pool_("localize worker", options_.threads, options_.max_queued_requests),
      invalid_log_(std::chrono::seconds(5)),
      auth_log_(std::chrono::seconds(5)) {
  options_.sessions.max_features_per_camera = options_.max_features_per_camera;
  metrics_ = std::make_unique<ServerMetrics>([this] { return CollectStats(); });
  store_ = options_.store;
  sessions_ = std::make_unique<SessionRegistry>(maps_, options_.sessions, metrics_.get(), store_.get());
}

namespace {

// Runs `task` once on each of the pool's `threads` workers: every task waits until all have
// started, so no worker takes two. Returns when all have run.
void OnEachWorker(WorkerPool& pool, int threads, const std::function<void()>& task) {
  struct Barrier {
    std::mutex mutex;
    std::condition_variable all;
    int arrived = 0;
  };
  auto barrier = std::make_shared<Barrier>();
  auto arrive = [barrier] {
    std::lock_guard<std::mutex> lock(barrier->mutex);
    ++barrier->arrived;
    barrier->all.notify_all();
  };
  for (int i = 0; i < threads; ++i) {
    const bool posted = pool.Post([barrier, threads, task, arrive] {
      try {
        task();
      } catch (const std::exception& error) {  // a warm-up that fails must not hang the start
        spdlog::warn("warm-up failed: {}", error.what());
      }
      arrive();
      std::unique_lock<std::mutex> lock(barrier->mutex);
      barrier->all.wait(lock, [&] { return barrier->arrived >= threads; });
    });
    if (!posted) arrive();
  }
  std::unique_lock<std::mutex> lock(barrier->mutex);
  barrier->all.wait(lock, [&] { return barrier->arrived >= threads; });
}

}  // namespace

void LocalizationService::WarmUpWorkers() {
  const std::shared_ptr<const ServedMap> served = maps_.Current();
  const Timer timer;
  const std::function<void()> warm = [&served] { served->WarmUp(); };
  OnEachWorker(unary_pool_, options_.threads, warm);
  OnEachWorker(sessions_->pool(), options_.sessions.threads, warm);
  spdlog::info("workers warmed up in {:.0f} ms ({} localize, {} session)", timer.ElapsedMs(),
               options_.threads, options_.sessions.threads);
}

LocalizationService::~LocalizationService() {
  StopWorkers();
  // Sessions end (and their strands finish) before the map store they read goes.
  sessions_.reset();
}

grpc::Status LocalizationService::Authorize(grpc::CallbackServerContext* context, const char* rpc,
                                            bool operator_rpc, Credential* credential) {
  if (!options_.authenticator) {
    credential->name = "anonymous";
    credential->role = Role::kOperator;
    credential->any_vehicle = true;
    return grpc::Status::OK;
  }
  std::string authorization, certificate;
  const auto& metadata = context->client_metadata();
  const auto found = metadata.find("authorization");
  if (found != metadata.end()) authorization.assign(found->second.data(), found->second.size());
  const std::shared_ptr<const grpc::AuthContext> auth = context->auth_context();
  if (auth && auth->IsPeerAuthenticated()) {
    const auto names = auth->FindPropertyValues("x509_common_name");
    if (!names.empty()) certificate.assign(names.front().data(), names.front().size());
  }
  const Authenticator::Result result = options_.authenticator->Authenticate(authorization, certificate);
  grpc::Status status = grpc::Status::OK;
  if (!result.ok) {
    ++unauthenticated_;
    status = grpc::Status(grpc::StatusCode::UNAUTHENTICATED, std::string(rpc) + ": " + result.error);
  } else if (operator_rpc && result.credential.role != Role::kOperator) {
    ++permission_denied_;
    status = grpc::Status(grpc::StatusCode::PERMISSION_DENIED,
                          std::string(rpc) + ": credential '" + result.credential.name +
                              "' has the vehicle role; this call needs the operator role");
  }
  if (!status.ok()) {
    uint64_t suppressed = 0;
    if (auth_log_.Allow(&suppressed))
      spdlog::warn("{} from {}: {} ({} more refusals not logged in the last 5 s)", rpc,
                   EscapeForLog(context->peer()), EscapeForLog(status.error_message()), suppressed);
    return status;
  }
  *credential = result.credential;
  return grpc::Status::OK;
}

template <typename Request>
bool LocalizationService::Admit(grpc::CallbackServerContext* context, grpc::ServerUnaryReactor* reactor,
                                const char* rpc, bool operator_rpc, const grpc::ByteBuffer* bytes,
                                Request* request, Credential* credential) {
  if (grpc::Status status = Authorize(context, rpc, operator_rpc, credential); !status.ok()) {
    Answer(reactor, rpc, status);
    return false;
  }
  if (!ParseRequest(bytes, request)) {
    Answer(reactor, rpc, NotParsed<Request>());
    return false;
  }
  return true;
}

void LocalizationService::StopWorkers() {
  unary_pool_.Stop();
  std::thread reload;
  {
    std::lock_guard<std::mutex> lock(reload_mutex_);
    stopping_ = true;
    reload.swap(reload_thread_);
  }
  // A map load is not interrupted: shutdown waits for it (docs/API.md, "Map reload").
  if (reload.joinable()) reload.join();
}

void LocalizationService::Answer(grpc::ServerUnaryReactor* reactor, const char* rpc,
                                 const grpc::Status& status) {
  metrics_->CountCall(rpc, status.error_code());
  reactor->Finish(status);
}

void LocalizationService::CountRefused() {
  ++localize_refused_;
  last_refusal_ns_ = std::chrono::duration_cast<std::chrono::nanoseconds>(
                         std::chrono::steady_clock::now().time_since_epoch())
                         .count();
}

bool LocalizationService::Saturated() const {
  const int64_t last = last_refusal_ns_;
  if (last == 0) return false;
  const int64_t now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::steady_clock::now().time_since_epoch())
                          .count();
  if (now - last > 1000000000) return false;
  const size_t capacity = options_.max_queued_requests + static_cast<size_t>(options_.threads);
  return inflight_calls_ * 4 >= capacity * 3 || inflight_bytes_ * 4 >= options_.max_inflight_bytes * 3;
}

namespace {

// A unary call's reactor that counts itself live until gRPC is done with the call (its answer
// handed to the transport, or the call cancelled): the drain's measure of work left
// (live_calls()).
class LiveUnaryReactor final : public grpc::ServerUnaryReactor {
 public:
  explicit LiveUnaryReactor(std::atomic<int64_t>* live) : live_(live) { ++*live_; }
  void OnDone() override {
    --*live_;
    delete this;
  }

 private:
  std::atomic<int64_t>* const live_;
};

}  // namespace

grpc::ServerUnaryReactor* LocalizationService::NewUnaryReactor() { return new LiveUnaryReactor(&live_calls_); }

grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>* LocalizationService::Session(
    grpc::CallbackServerContext* context) {
  Credential credential;
  const grpc::Status status = Authorize(context, "Session", /*operator_rpc=*/false, &credential);
  return new SessionStream(sessions_.get(), context, options_.max_queued_responses,
                           status, std::move(credential), &live_calls_);
}

grpc::ServerUnaryReactor* LocalizationService::GetMapInfo(grpc::CallbackServerContext* context,
                                                          const grpc::ByteBuffer* request,
                                                          grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = NewUnaryReactor();
  Credential credential;
  v1::GetMapInfoRequest parsed;
  if (!Admit(context, reactor, "GetMapInfo", false, request, &parsed, &credential)) return reactor;
  WriteResponse(maps_.Current()->info(), response);
  Answer(reactor, "GetMapInfo", grpc::Status::OK);
  return reactor;
}

grpc::ServerUnaryReactor* LocalizationService::Localize(grpc::CallbackServerContext* context,
                                                        const grpc::ByteBuffer* request,
                                                        grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = NewUnaryReactor();
  Credential credential;
  if (grpc::Status status = Authorize(context, "Localize", false, &credential); !status.ok()) {
    Answer(reactor, "Localize", status);
    return reactor;
  }
  ++localize_requests_;
  // The memory budget: the request's bytes (about twice that once decoded) are reserved until
  // the call ends; past the budget the call is refused before it is decoded.
  const size_t bytes = request->Length();
  if (inflight_bytes_.fetch_add(bytes) + bytes > options_.max_inflight_bytes) {
    inflight_bytes_ -= bytes;
    CountRefused();
    Answer(reactor, "Localize", grpc::Status(
        grpc::StatusCode::RESOURCE_EXHAUSTED,
        "the server is localizing " + std::to_string(options_.max_inflight_bytes >> 20) +
            " MiB of requests (--max-inflight-mb); retry after a short backoff"));
    return reactor;
  }
  auto parsed = std::make_shared<v1::LocalizeRequest>();
  if (!ParseRequest(request, parsed.get())) {
    inflight_bytes_ -= bytes;
    ++localize_invalid_;
    Answer(reactor, "Localize", NotParsed<v1::LocalizeRequest>());
    return reactor;
  }
  ++inflight_calls_;
  const bool queued = unary_pool_.TryPost([this, context, reactor, parsed, response, bytes] {
    try {
      RunLocalize(context, reactor, *parsed, response);
    } catch (const std::exception& error) {  // not expected (inputs were checked): still Finish
      spdlog::error("Localize from {}: {}", EscapeForLog(context->peer()), error.what());
      Answer(reactor, "Localize", grpc::Status(grpc::StatusCode::INTERNAL,
                                   std::string("localization failed: ") + error.what()));
    }
    inflight_bytes_ -= bytes;
    --inflight_calls_;
  });
  if (!queued) {
    inflight_bytes_ -= bytes;
    --inflight_calls_;
    CountRefused();
    Answer(reactor, "Localize", grpc::Status(
        grpc::StatusCode::RESOURCE_EXHAUSTED,
        "the server's " + std::to_string(options_.max_queued_requests) +
            " queued Localize calls are waiting for its workers; retry after a short backoff "
            "(100 ms or more)"));
  }
  return reactor;
}

void LocalizationService::RunLocalize(grpc::CallbackServerContext* context,
                                      grpc::ServerUnaryReactor* reactor,
                                      const v1::LocalizeRequest& request,
                                      grpc::ByteBuffer* response) {
  if (context->IsCancelled()) {  // the client gave up (deadline, cancel) while it waited
    Answer(reactor, "Localize", grpc::Status(grpc::StatusCode::CANCELLED, "cancelled before it was localized"));
    return;
  }
  // The map current now serves this call to its end, whatever a reload swaps in meanwhile.
  const std::shared_ptr<const ServedMap> served = maps_.Current();
  LocalizeInput input;
  try {
    input = LocalizeInputFromProto(request, served->geodetic_origin(), options_.localizer.mode,
                                   options_.max_features_per_camera);
  } catch (const InputError& error) {
    ++localize_invalid_;
    uint64_t suppressed = 0;
    if (invalid_log_.Allow(&suppressed))
      spdlog::warn("Localize from {}: invalid request: {} ({} more not logged in the last 5 s)",
                   EscapeForLog(context->peer()), EscapeForLog(error.what()), suppressed);
    Answer(reactor, "Localize", grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, error.what()));
    return;
  }
  const RigFrame& frame = input.frame;
  ServedResult served_result;
  {
    std::ostringstream what;
    what << "Localize from " << context->peer() << " t=" << frame.timestamp;
    const Watchdog::Scope scope(&sessions_->watchdog(), what.str());
    const std::function<bool()> cancelled = [context] { return context->IsCancelled(); };
    served_result = served->Localize(input.rig, frame, input.mode, input.prior ? &*input.prior : nullptr,
                                     &cancelled, input.ratio);
  }
  // With a stated exposure delay, the pose at the frame's timestamp (the request has a twist).
  if (frame.twist) MoveResultToFrameTimestamp(frame.exposure, *frame.twist, &served_result.result);
  const LocalizationResult& result = served_result.result;
  if (context->IsCancelled()) {
    Answer(reactor, "Localize", grpc::Status(grpc::StatusCode::CANCELLED, result.reason));
    return;
  }
  v1::LocalizeResponse out;
  ToProto(served_result, frame.timestamp, input.return_inliers, &out);
  WriteResponse(out, response);
  if (result.status == LocalizationStatus::kLocalized) ++localize_localized_;
  metrics_->ObserveLocalization("unary", result);
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (localize_ms_.size() >= 10000) localize_ms_.erase(localize_ms_.begin(), localize_ms_.begin() + 5000);
    localize_ms_.push_back(result.stats.time_total_ms);
  }
  spdlog::debug("Localize t={:.3f}: {} ({} inliers, {:.1f} ms)", frame.timestamp,
                StatusName(result.status), result.stats.num_inliers, result.stats.time_total_ms);
  Answer(reactor, "Localize", grpc::Status::OK);
}

grpc::ServerUnaryReactor* LocalizationService::GetServerStats(grpc::CallbackServerContext* context,
                                                              const grpc::ByteBuffer* request,
                                                              grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = NewUnaryReactor();
  Credential credential;
  v1::GetServerStatsRequest parsed;
  if (!Admit(context, reactor, "GetServerStats", true, request, &parsed, &credential)) return reactor;
  const v1::ServerStats stats = CollectStats();
  WriteResponse(stats, response);
  Answer(reactor, "GetServerStats", grpc::Status::OK);
  return reactor;
}

v1::ServerStats LocalizationService::CollectStats() const {
  v1::ServerStats stats;
  stats.set_uptime_s(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count());
  stats.set_localize_requests(localize_requests_);
  stats.set_localize_invalid(localize_invalid_);
  stats.set_localize_localized(localize_localized_);
  stats.set_localize_refused(localize_refused_);
  stats.set_calls_unauthenticated(unauthenticated_);
  stats.set_calls_permission_denied(permission_denied_);
  const std::shared_ptr<const ServedMap> served = maps_.Current();
  stats.set_map_id(served->id());
  stats.set_map_generation(served->generation());
  stats.set_map_reloads_failed(reloads_failed_);
  stats.set_localize_inflight(inflight_calls_);
  stats.set_localize_inflight_bytes(inflight_bytes_);
  stats.set_saturated(Saturated());
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (!localize_ms_.empty()) {
      stats.set_localize_ms_median(Percentile(localize_ms_, 0.5));
      stats.set_localize_ms_p99(Percentile(localize_ms_, 0.99));
    }
  }
  sessions_->AddServerStats(&stats);
  if (store_) store_->AddStats(stats.mutable_session_store());
  return stats;
}

grpc::ServerUnaryReactor* LocalizationService::ReloadMap(grpc::CallbackServerContext* context,
                                                         const grpc::ByteBuffer* request,
                                                         grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = NewUnaryReactor();
  Credential credential;
  v1::ReloadMapRequest parsed;
  if (!Admit(context, reactor, "ReloadMap", true, request, &parsed, &credential)) return reactor;
  spdlog::info("ReloadMap from {} ({}): map_file '{}'{}", EscapeForLog(context->peer()),
               EscapeForLog(credential.name), EscapeForLog(parsed.map_file()),
               parsed.force() ? ", forced" : "");
  // The reactor is finished by the reload thread; a client that goes meanwhile does not stop
  // the load (the answer is dropped by gRPC).
  const grpc::Status started = StartReload(
      parsed, /*skip_unchanged=*/false,
      [this, reactor, response](const grpc::Status& status, const v1::ReloadMapResponse& out) {
        if (status.ok()) WriteResponse(out, response);
        Answer(reactor, "ReloadMap", status);
      });
  if (!started.ok()) Answer(reactor, "ReloadMap", started);
  return reactor;
}

grpc::Status LocalizationService::StartReload(const v1::ReloadMapRequest& request,
                                              bool skip_unchanged, ReloadDone done) {
  const std::string& name = request.map_file();
  if (name.find('/') != std::string::npos || name == "." || name == ".." ||
      name.find('\0') != std::string::npos)
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                        "map_file '" + EscapeForLog(name) +
                            "' must be a file name in the served map's directory, without '/'");
  const std::shared_ptr<const ServedMap> current = maps_.Current();
  const std::filesystem::path served_path(current->path());
  const std::string path = name.empty() ? current->path() : (served_path.parent_path() / name).string();
  if (skip_unchanged && name.empty()) {
    try {
      if (StampOfMap(path) == current->stamp()) {
        spdlog::info("map reload: {} is unchanged since it was loaded; not reloaded",
                     served_path.filename().string());
        v1::ReloadMapResponse out;
        *out.mutable_map() = current->info();
        out.set_previous_generation(current->generation());
        done(grpc::Status::OK, out);
        return grpc::Status::OK;
      }
    } catch (const InputError&) {  // reported by the load below
    }
  }
  std::unique_lock<std::mutex> lock(reload_mutex_);
  if (stopping_)
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "the server is shutting down");
  if (reloading_)
    return grpc::Status(grpc::StatusCode::ABORTED,
                        "a map reload is in progress; retry when it has finished");
  reloading_ = true;
  // The previous reload has answered; it may still be freeing the old map: joined outside the
  // lock, so that nothing waits on a callback thread behind it but this call.
  std::thread previous = std::move(reload_thread_);
  reload_thread_ = std::thread([this, path, force = request.force(), done = std::move(done)] {
    // The reload counts as finished before its answer goes out: a caller that reloads again as
    // soon as it has the answer is not refused.
    bool answered = false;
    const ReloadDone finish = [this, &done, &answered](const grpc::Status& status,
                                                       const v1::ReloadMapResponse& out) {
      answered = true;
      {
        std::lock_guard<std::mutex> lock(reload_mutex_);
        reloading_ = false;
      }
      done(status, out);
    };
    try {
      Reload(path, force, finish);
    } catch (const std::exception& error) {  // not expected: the call is still answered
      spdlog::error("map reload failed: {}", error.what());
      if (!answered)
        finish(grpc::Status(grpc::StatusCode::INTERNAL, std::string("map reload failed: ") + error.what()),
               v1::ReloadMapResponse());
    }
  });
  lock.unlock();
  if (previous.joinable()) previous.join();
  return grpc::Status::OK;
}

void LocalizationService::Reload(const std::string& path, bool force, ReloadDone done) {
  const std::string file = std::filesystem::path(path).filename().string();
  auto fail = [&](grpc::StatusCode code, const std::string& message) {
    ++reloads_failed_;
    spdlog::error("map reload of {} refused; the map being served stays: {}", file, message);
    done(grpc::Status(code, message), v1::ReloadMapResponse());
  };
  const std::shared_ptr<const ServedMap> current = maps_.Current();
  Timer timer;
  std::shared_ptr<const ServedMap> next;
  try {
    next = ServedMap::Load(path, options_.localizer, current->generation() + 1, options_.region,
                           TileLoading::kAtStart);  // every tile checked before the swap
  } catch (const InputError& error) {
    // The server's own paths stay out of the answer: the file is named by its name.
    std::string message = error.what();
    for (size_t at; (at = message.find(path)) != std::string::npos;) message.replace(at, path.size(), file);
    fail(grpc::StatusCode::FAILED_PRECONDITION, message);
    return;
  } catch (const std::bad_alloc&) {
    fail(grpc::StatusCode::RESOURCE_EXHAUSTED,
         "not enough memory to load " + file + " next to the map being served");
    return;
  }
  const double load_s = timer.ElapsedMs() / 1000;
  const bool frame_changed = next->frame() != current->frame();
  if (frame_changed && !force) {
    fail(grpc::StatusCode::FAILED_PRECONDITION,
         file + " is in another frame (geodetic origin " + next->frame() + ", served: " +
             current->frame() + "); give force to swap it in and end every session");
    return;
  }
  const std::shared_ptr<const ServedMap> previous = maps_.Swap(next);
  v1::ReloadMapResponse out;
  if (frame_changed)
    out.set_sessions_ended(sessions_->EndAllForMapChange(
        "the server's map changed frame (a forced reload): reopen the session with the rig"));
  *out.mutable_map() = next->info();
  out.set_previous_generation(previous->generation());
  out.set_load_s(load_s);
  spdlog::info("map reloaded: {} (id {}, generation {}, {} points) replaces id {} (generation {}) "
               "after a {:.1f} s load{}",
               file, next->id(), next->generation(), next->info().num_points(), previous->id(),
               previous->generation(), load_s,
               frame_changed ? "; frame changed, sessions ended: " + std::to_string(out.sessions_ended()) : "");
  done(grpc::Status::OK, out);
  // `previous` is freed here, or by the last call still using it.
}

}  // namespace rigloc

#include "server/localization_service.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <cmath>
#include <sstream>

#include "core/eval/evaluation.h"
#include "core/map/map_file.h"
#include "core/util/strings.h"
#include "proto/convert.h"
#include "server/api_conversion.h"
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

LocalizationService::LocalizationService(std::shared_ptr<const Map> map, ServiceOptions options)
    : map_(std::move(map)),
      options_(std::move(options)),
      localizer_(*map_, options_.localizer),
      unary_pool_("localize worker", options_.threads, options_.max_queued_requests),
      invalid_log_(std::chrono::seconds(5)),
      auth_log_(std::chrono::seconds(5)) {
  geodetic_origin_ = MapGeodeticOrigin(*map_);
  options_.sessions.max_features_per_camera = options_.max_features_per_camera;
  sessions_ = std::make_unique<SessionRegistry>(localizer_, geodetic_origin_, options_.sessions);
  const MapStats stats = ComputeMapStats(*map_);
  map_info_.set_num_points(stats.num_points);
  map_info_.set_num_images(stats.num_images);
  map_info_.set_num_words(stats.num_words);
  map_info_.set_num_entries(stats.num_entries);
  map_info_.set_empty_words(stats.empty_words);
  map_info_.set_list_size_mean(stats.list_size_mean);
  map_info_.set_list_size_median(stats.list_size_median);
  map_info_.set_list_size_p99(stats.list_size_p99);
  map_info_.set_list_size_max(stats.list_size_max);
  map_info_.set_covisibility_mean(stats.covisibility_mean);
  for (const auto& [part, bytes] : stats.bytes) (*map_info_.mutable_bytes())[part] = bytes;
  // Paths of the machine that built the map (source.*) are reduced to their file names.
  for (const auto& [key, value] : map_->metadata)
    (*map_info_.mutable_metadata())[key] =
        key.rfind("source.", 0) == 0 ? std::filesystem::path(value).filename().string() : value;
  map_info_.set_map_file_version(kMapFileVersion);
  // The file's name only: a client learns nothing of the server's file system.
  map_info_.set_map_path(std::filesystem::path(options_.map_path).filename().string());
}

LocalizationService::~LocalizationService() { StopWorkers(); }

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

void LocalizationService::StopWorkers() { unary_pool_.Stop(); }

grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>* LocalizationService::Session(
    grpc::CallbackServerContext* context) {
  Credential credential;
  const grpc::Status status = Authorize(context, "Session", /*operator_rpc=*/false, &credential);
  return new SessionStream(sessions_.get(), context->peer(), options_.max_queued_responses,
                           status, std::move(credential));
}

grpc::ServerUnaryReactor* LocalizationService::GetMapInfo(grpc::CallbackServerContext* context,
                                                          const grpc::ByteBuffer* request,
                                                          grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  Credential credential;
  if (grpc::Status status = Authorize(context, "GetMapInfo", false, &credential); !status.ok()) {
    reactor->Finish(status);
    return reactor;
  }
  v1::GetMapInfoRequest parsed;
  if (!ParseRequest(request, &parsed)) {
    reactor->Finish(NotParsed<v1::GetMapInfoRequest>());
    return reactor;
  }
  WriteResponse(map_info_, response);
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

grpc::ServerUnaryReactor* LocalizationService::Localize(grpc::CallbackServerContext* context,
                                                        const grpc::ByteBuffer* request,
                                                        grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  Credential credential;
  if (grpc::Status status = Authorize(context, "Localize", false, &credential); !status.ok()) {
    reactor->Finish(status);
    return reactor;
  }
  ++localize_requests_;
  // The memory budget: the request's bytes (about twice that once decoded) are reserved until
  // the call ends; past the budget the call is refused before it is decoded.
  const size_t bytes = request->Length();
  if (inflight_bytes_.fetch_add(bytes) + bytes > options_.max_inflight_bytes) {
    inflight_bytes_ -= bytes;
    ++localize_refused_;
    reactor->Finish(grpc::Status(
        grpc::StatusCode::RESOURCE_EXHAUSTED,
        "the server is localizing " + std::to_string(options_.max_inflight_bytes >> 20) +
            " MiB of requests (--max-inflight-mb); retry after a short backoff"));
    return reactor;
  }
  auto parsed = std::make_shared<v1::LocalizeRequest>();
  if (!ParseRequest(request, parsed.get())) {
    inflight_bytes_ -= bytes;
    ++localize_invalid_;
    reactor->Finish(NotParsed<v1::LocalizeRequest>());
    return reactor;
  }
  const bool queued = unary_pool_.TryPost([this, context, reactor, parsed, response, bytes] {
    try {
      RunLocalize(context, reactor, *parsed, response);
    } catch (const std::exception& error) {  // not expected (inputs were checked): still Finish
      spdlog::error("Localize from {}: {}", EscapeForLog(context->peer()), error.what());
      reactor->Finish(grpc::Status(grpc::StatusCode::INTERNAL,
                                   std::string("localization failed: ") + error.what()));
    }
    inflight_bytes_ -= bytes;
  });
  if (!queued) {
    inflight_bytes_ -= bytes;
    ++localize_refused_;
    reactor->Finish(grpc::Status(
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
    reactor->Finish(grpc::Status(grpc::StatusCode::CANCELLED, "cancelled before it was localized"));
    return;
  }
  LocalizeInput input;
  try {
    input = LocalizeInputFromProto(request, geodetic_origin_, options_.localizer.mode,
                                   options_.max_features_per_camera);
  } catch (const InputError& error) {
    ++localize_invalid_;
    uint64_t suppressed = 0;
    if (invalid_log_.Allow(&suppressed))
      spdlog::warn("Localize from {}: invalid request: {} ({} more not logged in the last 5 s)",
                   EscapeForLog(context->peer()), EscapeForLog(error.what()), suppressed);
    reactor->Finish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, error.what()));
    return;
  }
  const RigFrame& frame = input.frame;
  LocalizationResult result;
  {
    std::ostringstream what;
    what << "Localize from " << context->peer() << " t=" << frame.timestamp;
    const Watchdog::Scope scope(&sessions_->watchdog(), what.str());
    const std::function<bool()> cancelled = [context] { return context->IsCancelled(); };
    result = localizer_.Localize(input.rig, frame, input.mode, input.prior ? &*input.prior : nullptr,
                                 &cancelled);
  }
  if (context->IsCancelled()) {
    reactor->Finish(grpc::Status(grpc::StatusCode::CANCELLED, result.reason));
    return;
  }
  v1::LocalizeResponse out;
  ToProto(result, frame.timestamp, input.return_inliers, &out);
  WriteResponse(out, response);
  if (result.status == LocalizationStatus::kLocalized) ++localize_localized_;
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (localize_ms_.size() >= 10000) localize_ms_.erase(localize_ms_.begin(), localize_ms_.begin() + 5000);
    localize_ms_.push_back(result.stats.time_total_ms);
  }
  spdlog::debug("Localize t={:.3f}: {} ({} inliers, {:.1f} ms)", frame.timestamp,
                StatusName(result.status), result.stats.num_inliers, result.stats.time_total_ms);
  reactor->Finish(grpc::Status::OK);
}

grpc::ServerUnaryReactor* LocalizationService::GetServerStats(grpc::CallbackServerContext* context,
                                                              const grpc::ByteBuffer* request,
                                                              grpc::ByteBuffer* response) {
  grpc::ServerUnaryReactor* reactor = context->DefaultReactor();
  Credential credential;
  if (grpc::Status status = Authorize(context, "GetServerStats", true, &credential); !status.ok()) {
    reactor->Finish(status);
    return reactor;
  }
  v1::GetServerStatsRequest parsed;
  if (!ParseRequest(request, &parsed)) {
    reactor->Finish(NotParsed<v1::GetServerStatsRequest>());
    return reactor;
  }
  v1::ServerStats stats;
  stats.set_uptime_s(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count());
  stats.set_localize_requests(localize_requests_);
  stats.set_localize_invalid(localize_invalid_);
  stats.set_localize_localized(localize_localized_);
  stats.set_localize_refused(localize_refused_);
  stats.set_calls_unauthenticated(unauthenticated_);
  stats.set_calls_permission_denied(permission_denied_);
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (!localize_ms_.empty()) {
      stats.set_localize_ms_median(Percentile(localize_ms_, 0.5));
      stats.set_localize_ms_p99(Percentile(localize_ms_, 0.99));
    }
  }
  sessions_->AddServerStats(&stats);
  WriteResponse(stats, response);
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

}  // namespace rigloc

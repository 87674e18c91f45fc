#include "server/localization_service.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <deque>
#include <mutex>
#include <optional>

#include "core/eval/evaluation.h"
#include "core/map/map_file.h"
#include "proto/convert.h"
#include "server/api_conversion.h"

namespace rigloc {
namespace {

// One Session stream: reads requests one at a time and hands them to the SessionManager; is the
// ResponseSink of its session, writing queued responses one at a time. When the queue is full
// the oldest queued fused pose is dropped (a fused pose is superseded by the next one).
class SessionStream final
    : public grpc::ServerBidiReactor<v1::SessionRequest, v1::SessionResponse> {
 public:
  SessionStream(SessionManager* manager, std::string peer, size_t max_queued)
      : manager_(manager), sink_(std::make_shared<Sink>(this, max_queued)), peer_(std::move(peer)) {
    StartRead(&request_);
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // the client half-closed or the call ended
      if (session_) manager_->Detach(session_, sink_.get());
      sink_->End(grpc::Status::OK);
      return;
    }
    if (!session_) {
      if (request_.message_case() != v1::SessionRequest::kOpen) {
        sink_->End(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                "the first request of a session must be 'open'"));
        return;
      }
      SessionManager::OpenResult opened = manager_->Open(request_.open(), sink_);
      if (!opened.session) {
        spdlog::warn("Session from {}: {}", peer_, opened.error);
        sink_->End(grpc::Status(static_cast<grpc::StatusCode>(opened.error_code), opened.error));
        return;
      }
      session_ = std::move(opened.session);
    } else if (request_.message_case() == v1::SessionRequest::kClose) {
      manager_->Close(session_);
      sink_->End(grpc::Status::OK);
      return;
    } else {
      manager_->Handle(session_, request_);
    }
    StartRead(&request_);
  }

  void OnWriteDone(bool ok) override { sink_->WriteDone(ok); }

  void OnDone() override {
    sink_->Detach();
    if (session_) manager_->Detach(session_, sink_.get());
    delete this;
  }

 private:
  class Sink final : public ResponseSink {
   public:
    Sink(SessionStream* stream, size_t max_queued) : stream_(stream), max_queued_(max_queued) {}

    void Send(v1::SessionResponse response) override {
      std::unique_lock<std::mutex> lock(mutex_);
      if (!stream_ || finish_requested_) return;
      if (queue_.size() >= max_queued_) {
        // Keep the response being written (front); drop the oldest queued fused pose, else this.
        auto it = std::find_if(queue_.begin() + 1, queue_.end(), [](const auto& queued) {
          return queued.message_case() == v1::SessionResponse::kFused;
        });
        ++dropped_;
        if (it == queue_.end()) return;
        queue_.erase(it);
      }
      queue_.push_back(std::move(response));
      if (writing_) return;
      writing_ = true;
      const v1::SessionResponse* next = &queue_.front();
      SessionStream* stream = stream_;
      lock.unlock();
      stream->StartWrite(next);
    }

    void End() override { End(grpc::Status::OK); }
    void End(const grpc::Status& status) {
      std::unique_lock<std::mutex> lock(mutex_);
      if (!stream_ || finish_requested_) return;
      finish_requested_ = true;
      status_ = status;
      if (writing_) return;  // WriteDone finishes after the last write
      SessionStream* stream = stream_;
      lock.unlock();
      stream->Finish(status);
    }

    void WriteDone(bool ok) {
      std::unique_lock<std::mutex> lock(mutex_);
      queue_.pop_front();
      if (!ok) queue_.clear();  // the stream is broken; OnDone follows
      if (!queue_.empty()) {
        const v1::SessionResponse* next = &queue_.front();
        lock.unlock();
        stream_->StartWrite(next);
        return;
      }
      writing_ = false;
      if (finish_requested_ && ok) {
        SessionStream* stream = stream_;
        lock.unlock();
        stream->Finish(status_);
      }
    }

    void Detach() {
      std::lock_guard<std::mutex> lock(mutex_);
      stream_ = nullptr;
    }

    size_t dropped() const override {
      std::lock_guard<std::mutex> lock(mutex_);
      return dropped_;
    }

   private:
    mutable std::mutex mutex_;
    SessionStream* stream_;
    const size_t max_queued_;
    std::deque<v1::SessionResponse> queue_;  // front: being written
    bool writing_ = false;
    bool finish_requested_ = false;
    grpc::Status status_;
    size_t dropped_ = 0;
  };

  SessionManager* manager_;
  std::shared_ptr<Sink> sink_;
  std::string peer_;
  v1::SessionRequest request_;
  std::shared_ptr<rigloc::Session> session_;
};

}  // namespace

LocalizationService::LocalizationService(std::shared_ptr<const Map> map, ServiceOptions options)
    : map_(std::move(map)), options_(std::move(options)), localizer_(*map_, options_.localizer) {
  geodetic_origin_ = MapGeodeticOrigin(*map_);
  options_.sessions.max_features_per_camera = options_.max_features_per_camera;
  sessions_ = std::make_unique<SessionManager>(localizer_, geodetic_origin_, options_.sessions);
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
  for (const auto& [key, value] : map_->metadata) (*map_info_.mutable_metadata())[key] = value;
  map_info_.set_map_file_version(kMapFileVersion);
  map_info_.set_map_path(options_.map_path);
}

grpc::ServerBidiReactor<v1::SessionRequest, v1::SessionResponse>* LocalizationService::Session(
    grpc::CallbackServerContext* context) {
  return new SessionStream(sessions_.get(), context->peer(), options_.max_queued_responses);
}

grpc::Status LocalizationService::GetMapInfo(grpc::ServerContext*, const v1::GetMapInfoRequest*,
                                             v1::MapInfo* response) {
  *response = map_info_;
  return grpc::Status::OK;
}

grpc::Status LocalizationService::Localize(grpc::ServerContext* context,
                                           const v1::LocalizeRequest* request,
                                           v1::LocalizeResponse* response) {
  ++localize_requests_;
  LocalizeInput input;
  try {
    input = LocalizeInputFromProto(*request, geodetic_origin_, options_.localizer.mode,
                                   options_.max_features_per_camera);
  } catch (const InputError& error) {
    spdlog::warn("Localize from {}: invalid request: {}", context->peer(), error.what());
    ++localize_invalid_;
    return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, error.what());
  }
  const RigFrame& frame = input.frame;
  const LocalizationResult result = localizer_.Localize(
      input.rig, frame, input.mode, input.prior ? &*input.prior : nullptr);
  ToProto(result, frame.timestamp, input.return_inliers, response);
  if (result.status == LocalizationStatus::kLocalized) ++localize_localized_;
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (localize_ms_.size() >= 10000) localize_ms_.erase(localize_ms_.begin(), localize_ms_.begin() + 5000);
    localize_ms_.push_back(result.stats.time_total_ms);
  }
  spdlog::debug("Localize t={:.3f}: {} ({} inliers, {:.1f} ms)", frame.timestamp,
                StatusName(result.status), result.stats.num_inliers, result.stats.time_total_ms);
  return grpc::Status::OK;
}

grpc::Status LocalizationService::GetServerStats(grpc::ServerContext*, const v1::GetServerStatsRequest*,
                                                 v1::ServerStats* response) {
  response->set_uptime_s(
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count());
  response->set_localize_requests(localize_requests_);
  response->set_localize_invalid(localize_invalid_);
  response->set_localize_localized(localize_localized_);
  {
    std::lock_guard<std::mutex> lock(localize_ms_mutex_);
    if (!localize_ms_.empty()) {
      response->set_localize_ms_median(Percentile(localize_ms_, 0.5));
      response->set_localize_ms_p99(Percentile(localize_ms_, 0.99));
    }
  }
  sessions_->AddServerStats(response);
  return grpc::Status::OK;
}

}  // namespace rigloc

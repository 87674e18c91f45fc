#include "client/session_replay.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <map>
#include <mutex>
#include <optional>
#include <thread>

#include "proto/convert.h"

namespace rigloc {


std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ChannelSecurity& security,
                                           bool own_connection) {
  grpc::ChannelArguments arguments;
  arguments.SetMaxReceiveMessageSize(64 << 20);
  arguments.SetMaxSendMessageSize(64 << 20);
  if (own_connection) arguments.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  if (!security.server_name.empty())
    arguments.SetString(GRPC_SSL_TARGET_NAME_OVERRIDE_ARG, security.server_name);
  if (security.ca_pem.empty())
    return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), arguments);
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = security.ca_pem;
  ssl.pem_cert_chain = security.cert_pem;
  ssl.pem_private_key = security.key_pem;
  std::shared_ptr<grpc::ChannelCredentials> credentials = grpc::SslCredentials(ssl);
  if (!security.token.empty())
    credentials = grpc::CompositeChannelCredentials(credentials,
                                                    grpc::AccessTokenCredentials(security.token));
  return grpc::CreateCustomChannel(address, credentials, arguments);
}

size_t FramesToReplay(const QueryTraversal& traversal, size_t max_frames) {
  return max_frames > 0 ? std::min(traversal.frames.size(), max_frames) : traversal.frames.size();
}

namespace {

double Seconds(std::chrono::steady_clock::duration d) { return std::chrono::duration<double>(d).count(); }

}  // namespace

namespace {

using Clock = std::chrono::steady_clock;
using SessionStream = grpc::ClientReaderWriter<v1::SessionRequest, v1::SessionResponse>;

// One vehicle's replay: the traversal's GPS fixes, VIO motions and frames sent in time order on
// a session stream (the writing thread), its answers read into the report (a reader thread);
// `mutex_` guards what both touch (the report and the send times). After a lost stream the
// replay goes on from where it stands on a new one.
class Replayer {
 public:
  Replayer(const QueryTraversal& traversal, const ReplayOptions& options, const std::atomic<bool>* stop)
      : traversal_(traversal), options_(options), stop_(stop),
        num_frames_(FramesToReplay(traversal, options.max_frames)),
        t0_(traversal.vio.empty() ? 0 : traversal.vio.front().timestamp_prev),
        t_end_(num_frames_ > 0 ? traversal.frames[num_frames_ - 1].timestamp + 1e-9 : t0_) {}

  // The wall-clock duration of the replay itself (0 when as fast as possible).
  double ReplaySeconds() const { return options_.speed > 0 ? (t_end_ + 1.0 - t0_) / options_.speed : 0; }
  bool stopped() const { return stop_ && stop_->load(); }
  ReplayReport& report() { return report_; }

  // Reads the stream's answers until it ends (the reader thread).
  void Read(SessionStream& stream, std::atomic<bool>& reconnect_asked, std::atomic<bool>& opened_here) {
    v1::SessionResponse response;
    while (stream.Read(&response)) {
      const auto now = Clock::now();
      std::lock_guard<std::mutex> lock(mutex_);
      switch (response.message_case()) {
        case v1::SessionResponse::kOpened:
          report_.opened = true;
          opened_here = true;
          report_.resumed = response.opened().resumed();
          if (response.opened().resumed()) report_.resumed_from = response.opened().resumed_from();
          if (!response.opened().note().empty())
            std::fprintf(stderr, "rigloc-client: %s: %s\n", options_.vehicle.c_str(),
                         response.opened().note().c_str());
          opened_vio_until_ = response.opened().resumed() ? response.opened().vio_until() : -1;
          opened_cv_.notify_all();
          break;
        case v1::SessionResponse::kFused:
          OnFused(response.fused(), now);
          break;
        case v1::SessionResponse::kFrame:
          OnFrame(response.frame(), now);
          break;
        case v1::SessionResponse::kDeferred:
          // The fusion's decision on a frame that was ahead of the VIO.
          ++report_.decisions[v1::FusionDecision_Name(response.deferred().fusion())];
          ++report_.deferred_decisions;
          break;
        case v1::SessionResponse::kError:
          ++report_.errors;
          std::fprintf(stderr, "rigloc-client: %s: session error: %s\n", options_.vehicle.c_str(),
                       response.error().message().c_str());
          break;
        case v1::SessionResponse::kClosed:
          report_.has_closed = true;
          report_.closed = response.closed();
          if (response.closed().reconnect()) reconnect_asked = true;
          break;
        default:
          break;
      }
    }
    std::lock_guard<std::mutex> lock(mutex_);
    ++streams_ended_;
    opened_cv_.notify_all();
  }

  // Opens the session, then sends from where the replay stands, at `speed` from `start`. True
  // when the replay is done (everything sent, the last answers waited for, closed unless it
  // detaches); false when the stream broke, the server asked for a reconnect or it stopped.
  bool Send(SessionStream& stream, Clock::time_point start, bool reconnecting,
            const std::atomic<bool>& reconnect_asked, const std::atomic<bool>& opened_here) {
    v1::SessionRequest request;
    auto* open = request.mutable_open();
    open->set_vehicle_id(options_.vehicle);
    // A reconnect may land on a server that does not hold the session: send the rig (a server
    // that does resumes it, since the rig is equal).
    if (!(options_.resume && !reconnecting)) ToProto(traversal_.rig, open->mutable_rig());
    open->mutable_options()->set_mode(options_.mode);
    bool ok = stream.Write(request);
    if (ok && reconnecting) ResendVioAfterOpen(opened_here);
    for (; ok && !stopped() && !reconnect_asked && next_vio_ < traversal_.vio.size(); ++next_vio_) {
      const VioMotion& motion = traversal_.vio[next_vio_];
      if (motion.timestamp_curr > t_end_ + 1.0) break;  // a second of VIO beyond the last frame
      if (options_.speed > 0)
        std::this_thread::sleep_until(
            start + std::chrono::microseconds(static_cast<long long>((motion.timestamp_curr - t0_) / options_.speed * 1e6)));
      ok = SendUpTo(stream, motion);
      if (options_.detach_after_frames > 0 && report_frames_sent() >= options_.detach_after_frames) {
        ++next_vio_;
        break;
      }
    }
    const bool done = !reconnect_asked && (next_vio_ >= traversal_.vio.size() ||
                                           traversal_.vio[next_vio_].timestamp_curr > t_end_ + 1.0 ||
                                           options_.detach_after_frames > 0);
    if (done && !stopped()) {
      // Let the last localizations come back before closing.
      std::this_thread::sleep_for(std::chrono::milliseconds(static_cast<int>(options_.linger_s * 1000)));
      if (ok && options_.detach_after_frames == 0 && !reconnect_asked) {
        request.Clear();
        request.mutable_close();
        stream.Write(request);
      }
    }
    return done;
  }

 private:
  // After a reconnect: waits for SessionOpened (up to 5 s), and when the session resumed with
  // less VIO than was sent (from the store, written at its last localization), goes back to
  // the first motion after its vio_until, so that the session's VIO has no gap.
  void ResendVioAfterOpen(const std::atomic<bool>& opened_here) {
    std::unique_lock<std::mutex> lock(mutex_);
    const size_t ended = streams_ended_;
    opened_cv_.wait_for(lock, std::chrono::seconds(5),
                        [&] { return opened_here.load() || streams_ended_ != ended; });
    if (opened_here && lost_at_) report_.resume_s.push_back(Seconds(Clock::now() - *lost_at_));
    if (!opened_here || opened_vio_until_ < 0) return;
    size_t first = next_vio_;
    while (first > 0 && traversal_.vio[first - 1].timestamp_curr > opened_vio_until_ + 1e-9) --first;
    // Only motions that continue the session's VIO (a fresh session's starts where it stands).
    if (first < next_vio_ && (opened_vio_until_ > 0 || first == 0)) {
      report_.vio_resent += next_vio_ - first;
      next_vio_ = first;
    }
  }

  // The GPS fixes up to the motion's time, the motion, then the frames up to it. False when the
  // stream broke.
  bool SendUpTo(SessionStream& stream, const VioMotion& motion) {
    v1::SessionRequest request;
    bool ok = true;
    while (options_.gps && next_gps_ < traversal_.gps.size() &&
           traversal_.gps[next_gps_].timestamp <= motion.timestamp_curr + 1e-9) {
      const GpsPrior& gps = traversal_.gps[next_gps_++];
      request.Clear();
      request.mutable_gps()->set_timestamp(gps.timestamp);
      ToProto(gps, request.mutable_gps()->mutable_prior());
      if (gps.sigma_position > 0) request.mutable_gps()->set_sigma_position_m(gps.sigma_position);
      if (gps.sigma_heading > 0) request.mutable_gps()->set_sigma_heading_deg(gps.sigma_heading * 180 / M_PI);
      ok = ok && stream.Write(request);
    }
    request.Clear();
    ToProto(motion, request.mutable_vio());
    {
      std::lock_guard<std::mutex> lock(mutex_);
      vio_sent_[motion.timestamp_curr] = Clock::now();
      ++report_.vio_sent;
    }
    ok = ok && stream.Write(request);
    while (ok && next_frame_ < num_frames_ &&
           traversal_.frames[next_frame_].timestamp <= motion.timestamp_curr + 1e-9) {
      request.Clear();
      ToProto(traversal_.frames[next_frame_], request.mutable_frame());
      size_t sent;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        frame_sent_[traversal_.frames[next_frame_].timestamp] = Clock::now();
        sent = ++report_.frames_sent;
      }
      ++next_frame_;
      ok = ok && stream.Write(request);
      if (options_.on_frame_sent) options_.on_frame_sent(sent);
    }
    return ok;
  }

  size_t report_frames_sent() {
    std::lock_guard<std::mutex> lock(mutex_);
    return report_.frames_sent;
  }

  // With mutex_ held.
  void OnFused(const v1::FusedPose& pose, Clock::time_point now) {
    auto it = vio_sent_.find(pose.timestamp());
    if (it != vio_sent_.end()) {
      report_.vio_latency_ms.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
      vio_sent_.erase(it);
    }
    if (pose.source() == v1::POSE_SOURCE_FUSED) {
      report_.fused.push_back({pose.timestamp(), FromProto(pose.world_from_rig(), "fused")});
      if (const auto covariance = CovarianceFromProto(pose.covariance(), "fused.covariance"))
        report_.fused_covariances.push_back({pose.timestamp(), *covariance});
    }
    if (pose.source() == v1::POSE_SOURCE_GPS) ++report_.gps_poses;
  }

  // With mutex_ held.
  void OnFrame(const v1::FrameResult& frame, Clock::time_point now) {
    const auto& localization = frame.localization();
    auto it = frame_sent_.find(localization.timestamp());
    if (it != frame_sent_.end()) {
      report_.frame_latency_ms.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
      // Earlier frames still listed were dropped by the server: they get no result.
      frame_sent_.erase(frame_sent_.begin(), std::next(it));
    }
    FrameStats stats;
    stats.timestamp = localization.timestamp();
    stats.status = v1::LocalizationStatus_Name(localization.status());
    stats.runtime_ms = localization.stats().time_total_ms();
    stats.num_features = localization.stats().num_features();
    stats.num_matches = localization.stats().num_matches();
    stats.num_inliers = localization.stats().num_inliers();
    stats.inliers_per_camera = JoinSemicolons(localization.stats().inliers_per_camera());
    stats.calibration_suspects = JoinSemicolons(localization.calibration_suspects());
    stats.reason = localization.reason();
    report_.frame_stats.push_back(stats);
    ++report_.decisions[v1::FusionDecision_Name(frame.fusion())];
    if (options_.verbose)
      std::fprintf(stderr, "%s frame t=%.3f: %s (%s), prior %s, fusion %s, deviation %.2f m %.2f deg\n",
                   options_.vehicle.c_str(), localization.timestamp(),
                   v1::LocalizationStatus_Name(localization.status()).c_str() + 20,
                   localization.reason().c_str(), v1::PriorSource_Name(frame.prior()).c_str() + 13,
                   v1::FusionDecision_Name(frame.fusion()).c_str() + 16, frame.position_deviation_m(),
                   frame.rotation_deviation_deg());
    if (localization.status() == v1::LOCALIZATION_STATUS_LOCALIZED) {
      report_.localizations.push_back({localization.timestamp(), FromProto(localization.world_from_rig(), "localization")});
      if (const auto covariance = CovarianceFromProto(localization.covariance(), "localization.covariance"))
        report_.localization_covariances.push_back({localization.timestamp(), *covariance});
    }
  }

  const QueryTraversal& traversal_;
  const ReplayOptions& options_;
  const std::atomic<bool>* stop_;
  const size_t num_frames_;
  const double t0_, t_end_;
  // Where the replay stands (the writing thread's); it goes on from here after a reconnect.
  size_t next_vio_ = 0, next_frame_ = 0, next_gps_ = 0;
  std::mutex mutex_;  // guards report_, the send times and opened_vio_until_ (with the reader)
  std::condition_variable opened_cv_;
  double opened_vio_until_ = -1;  // of the last SessionOpened; -1: not resumed
  size_t streams_ended_ = 0;      // the reader's streams that ended
 public:
  // When the stream was lost (set by ReplaySession before a reconnect; read by Send).
  std::optional<Clock::time_point> lost_at_;
  double LastVioTime() const { return next_vio_ > 0 ? traversal_.vio[next_vio_ - 1].timestamp_curr : -1; }

 private:
  ReplayReport report_;
  std::map<double, Clock::time_point> vio_sent_, frame_sent_;
};

}  // namespace

ReplayReport ReplaySession(v1::Localization::Stub& stub, const QueryTraversal& traversal,
                           const ReplayOptions& options, const std::atomic<bool>* stop) {
  if (options.start_delay_s > 0)
    std::this_thread::sleep_for(std::chrono::microseconds(static_cast<long long>(options.start_delay_s * 1e6)));
  const auto wall_start = Clock::now();
  Replayer replayer(traversal, options, stop);
  ReplayReport& report = replayer.report();  // the reader thread is joined before each use below
  const auto call_end = wall_start + std::chrono::microseconds(static_cast<long long>(
                                         (replayer.ReplaySeconds() + options.linger_s + options.slack_s) * 1e6));
  const auto start = Clock::now();
  bool reconnecting = false;  // the session was lost; reconnect attempts until the timeout
  auto lost_at = Clock::now();
  std::string region = options.region;
  while (true) {
    grpc::ClientContext context;
    // A proxy keeps a vehicle's stream on one replica by hashing this (deploy/haproxy.cfg), in
    // the region's replicas when one is named.
    context.AddMetadata("x-vehicle-id", options.vehicle);
    if (!region.empty()) context.AddMetadata("x-rigloc-region", region);
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::duration_cast<std::chrono::system_clock::duration>(call_end - Clock::now()));
    auto stream = stub.Session(&context);
    std::atomic<bool> reconnect_asked{false}, opened_here{false};
    std::thread reader([&] { replayer.Read(*stream, reconnect_asked, opened_here); });
    const bool replay_done = replayer.Send(*stream, start, reconnecting, reconnect_asked, opened_here);
    stream->WritesDone();
    reader.join();
    report.status = stream->Finish();
    if (replayer.stopped() || replay_done) break;
    // The first open refused by a draining server (UNAVAILABLE, its message saying to
    // reconnect) is retried like a lost session. No server at all fails at once, as before.
    const bool first_open_refused =
        !reconnecting && !opened_here && !report.opened &&
        report.status.error_code() == grpc::StatusCode::UNAVAILABLE &&
        report.status.error_message().find("reconnect") != std::string::npos;
    // A stream that broke: the server went away (UNAVAILABLE), a proxy in front reset the stream
    // of a replica that died (UNKNOWN "No status received", INTERNAL), or a draining replica's
    // shutdown cancelled it (CANCELLED: RST_STREAM CANCEL; this client never cancels its own).
    const grpc::StatusCode code = report.status.error_code();
    const bool lost = code == grpc::StatusCode::UNAVAILABLE || code == grpc::StatusCode::UNKNOWN ||
                      code == grpc::StatusCode::INTERNAL || code == grpc::StatusCode::CANCELLED;
    if ((opened_here && (reconnect_asked || lost)) || first_open_refused) {
      // The server asked for a reconnect (draining) or went away mid-replay.
      if (report.reconnects >= options.max_reconnects) break;
      ++report.reconnects;
      reconnecting = true;
      lost_at = Clock::now();
      replayer.lost_at_ = lost_at;
      if (report.first_loss_t < 0) report.first_loss_t = replayer.LastVioTime();
      std::fprintf(stderr, "rigloc-client: %s: %s; reconnecting (%zu)\n", options.vehicle.c_str(),
                   reconnect_asked ? report.closed.reason().c_str() : report.status.error_message().c_str(),
                   report.reconnects);
      if (reconnect_asked && report.closed.code() == v1::CLOSE_CODE_REGION && !report.closed.region().empty()) {
        // Reopened there at once, unless the same region was named last time too (the proxy has
        // no backend for it and sent the call to a replica of another region): then after a pause.
        const bool again = !report.regions.empty() && report.regions.back() == report.closed.region();
        region = report.closed.region();
        report.regions.push_back(region);
        report.has_closed = false;
        if (again) std::this_thread::sleep_for(std::chrono::milliseconds(500));
        continue;
      }
      report.has_closed = false;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    // A reconnect that did not open (the server, or the proxy's next replica, is not up yet):
    // try again until the reconnect timeout.
    if (reconnecting && !opened_here && Seconds(Clock::now() - lost_at) < options.reconnect_timeout_s) {
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      continue;
    }
    break;
  }
  report.wall_s = Seconds(Clock::now() - wall_start);
  return std::move(report);
}

}  // namespace rigloc

#include "client/session_replay.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <mutex>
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

ReplayReport ReplaySession(v1::Localization::Stub& stub, const QueryTraversal& traversal,
                           const ReplayOptions& options, const std::atomic<bool>* stop) {
  using Clock = std::chrono::steady_clock;
  auto stopped = [&] { return stop && stop->load(); };
  ReplayReport report;
  if (options.start_delay_s > 0)
    std::this_thread::sleep_for(std::chrono::microseconds(static_cast<long long>(options.start_delay_s * 1e6)));
  const auto wall_start = Clock::now();
  const size_t num_frames = FramesToReplay(traversal, options.max_frames);
  const double t0 = traversal.vio.empty() ? 0 : traversal.vio.front().timestamp_prev;
  const double t_end = num_frames > 0 ? traversal.frames[num_frames - 1].timestamp + 1e-9 : t0;
  const double replay_s = options.speed > 0 ? (t_end + 1.0 - t0) / options.speed : 0;
  const auto call_end = wall_start + std::chrono::microseconds(static_cast<long long>(
                                         (replay_s + options.linger_s + options.slack_s) * 1e6));

  std::mutex mutex;
  std::map<double, Clock::time_point> vio_sent, frame_sent;
  // Where the replay stands; it goes on from here after a reconnect.
  size_t next_vio = 0, next_frame = 0, next_gps = 0;
  const auto start = Clock::now();
  bool reconnecting = false;  // the session was lost; reconnect attempts until the timeout
  auto lost_at = Clock::now();
  while (true) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::duration_cast<std::chrono::system_clock::duration>(
                             call_end - Clock::now()));
    auto stream = stub.Session(&context);
    std::atomic<bool> reconnect_asked{false}, opened_here{false};
    std::thread reader([&] {
      v1::SessionResponse response;
      while (stream->Read(&response)) {
        const auto now = Clock::now();
        std::lock_guard<std::mutex> lock(mutex);
        switch (response.message_case()) {
          case v1::SessionResponse::kOpened:
            report.opened = true;
            opened_here = true;
            report.resumed = response.opened().resumed();
            break;
          case v1::SessionResponse::kFused: {
            const auto& pose = response.fused();
            auto it = vio_sent.find(pose.timestamp());
            if (it != vio_sent.end()) {
              report.vio_latency_ms.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
              vio_sent.erase(it);
            }
            if (pose.source() == v1::POSE_SOURCE_FUSED) {
              report.fused.push_back({pose.timestamp(), FromProto(pose.world_from_rig(), "fused")});
              if (const auto covariance = CovarianceFromProto(pose.covariance(), "fused.covariance"))
                report.fused_covariances.push_back({pose.timestamp(), *covariance});
            }
            if (pose.source() == v1::POSE_SOURCE_GPS) ++report.gps_poses;
            break;
          }
          case v1::SessionResponse::kFrame: {
            const auto& frame = response.frame();
            const auto& localization = frame.localization();
            auto it = frame_sent.find(localization.timestamp());
            if (it != frame_sent.end()) {
              report.frame_latency_ms.push_back(std::chrono::duration<double, std::milli>(now - it->second).count());
              // Earlier frames still listed were dropped by the server: they get no result.
              frame_sent.erase(frame_sent.begin(), std::next(it));
            }
            FrameStats stats;
            stats.timestamp = localization.timestamp();
            stats.status = v1::LocalizationStatus_Name(localization.status());
            stats.runtime_ms = localization.stats().time_total_ms();
            stats.num_features = localization.stats().num_features();
            stats.num_matches = localization.stats().num_matches();
            stats.num_inliers = localization.stats().num_inliers();
            report.frame_stats.push_back(stats);
            ++report.decisions[v1::FusionDecision_Name(frame.fusion())];
            if (options.verbose)
              std::fprintf(stderr, "%s frame t=%.3f: %s (%s), prior %s, fusion %s, deviation %.2f m %.2f deg\n",
                           options.vehicle.c_str(), localization.timestamp(),
                           v1::LocalizationStatus_Name(localization.status()).c_str() + 20,
                           localization.reason().c_str(),
                           v1::PriorSource_Name(frame.prior()).c_str() + 13,
                           v1::FusionDecision_Name(frame.fusion()).c_str() + 16,
                           frame.position_deviation_m(), frame.rotation_deviation_deg());
            if (localization.status() == v1::LOCALIZATION_STATUS_LOCALIZED) {
              report.localizations.push_back({localization.timestamp(),
                                              FromProto(localization.world_from_rig(), "localization")});
              if (const auto covariance =
                      CovarianceFromProto(localization.covariance(), "localization.covariance"))
                report.localization_covariances.push_back({localization.timestamp(), *covariance});
            }
            break;
          }
          case v1::SessionResponse::kDeferred:
            // The fusion's decision on a frame that was ahead of the VIO.
            ++report.decisions[v1::FusionDecision_Name(response.deferred().fusion())];
            ++report.deferred_decisions;
            break;
          case v1::SessionResponse::kError:
            ++report.errors;
            std::fprintf(stderr, "rigloc-client: %s: session error: %s\n", options.vehicle.c_str(),
                         response.error().message().c_str());
            break;
          case v1::SessionResponse::kClosed:
            report.has_closed = true;
            report.closed = response.closed();
            if (response.closed().reconnect()) reconnect_asked = true;
            break;
          default:
            break;
        }
      }
    });

    v1::SessionRequest request;
    auto* open = request.mutable_open();
    open->set_vehicle_id(options.vehicle);
    // A reconnect may land on a server that does not hold the session: send the rig (a server
    // that does resumes it, since the rig is equal).
    if (!(options.resume && !reconnecting)) ToProto(traversal.rig, open->mutable_rig());
    open->mutable_options()->set_mode(options.mode);
    bool ok = stream->Write(request);

    bool replay_done = false;
    for (; ok && !stopped() && !reconnect_asked && next_vio < traversal.vio.size(); ++next_vio) {
      const VioMotion& motion = traversal.vio[next_vio];
      if (motion.timestamp_curr > t_end + 1.0) break;  // a second of VIO beyond the last frame
      if (options.speed > 0)
        std::this_thread::sleep_until(
            start + std::chrono::microseconds(static_cast<long long>((motion.timestamp_curr - t0) / options.speed * 1e6)));
      while (options.gps && next_gps < traversal.gps.size() &&
             traversal.gps[next_gps].timestamp <= motion.timestamp_curr + 1e-9) {
        const GpsPrior& gps = traversal.gps[next_gps++];
        request.Clear();
        request.mutable_gps()->set_timestamp(gps.timestamp);
        ToProto(gps, request.mutable_gps()->mutable_prior());
        if (gps.sigma_position > 0) request.mutable_gps()->set_sigma_position_m(gps.sigma_position);
        if (gps.sigma_heading > 0)
          request.mutable_gps()->set_sigma_heading_deg(gps.sigma_heading * 180 / M_PI);
        ok = ok && stream->Write(request);
      }
      request.Clear();
      ToProto(motion, request.mutable_vio());
      {
        std::lock_guard<std::mutex> lock(mutex);
        vio_sent[motion.timestamp_curr] = Clock::now();
      }
      ok = ok && stream->Write(request);
      ++report.vio_sent;
      while (next_frame < num_frames &&
             traversal.frames[next_frame].timestamp <= motion.timestamp_curr + 1e-9) {
        request.Clear();
        ToProto(traversal.frames[next_frame], request.mutable_frame());
        {
          std::lock_guard<std::mutex> lock(mutex);
          frame_sent[traversal.frames[next_frame].timestamp] = Clock::now();
        }
        ++next_frame;
        ok = ok && stream->Write(request);
        ++report.frames_sent;
        if (options.on_frame_sent) options.on_frame_sent(report.frames_sent);
      }
      if (options.detach_after_frames > 0 && report.frames_sent >= options.detach_after_frames) {
        ++next_vio;
        break;
      }
    }
    replay_done = !reconnect_asked && (next_vio >= traversal.vio.size() ||
                                       traversal.vio[next_vio].timestamp_curr > t_end + 1.0 ||
                                       options.detach_after_frames > 0);
    if (replay_done && !stopped()) {
      // Let the last localizations come back before closing.
      std::this_thread::sleep_for(std::chrono::milliseconds(static_cast<int>(options.linger_s * 1000)));
      if (ok && options.detach_after_frames == 0 && !reconnect_asked) {
        request.Clear();
        request.mutable_close();
        stream->Write(request);
      }
    }
    stream->WritesDone();
    reader.join();
    report.status = stream->Finish();
    if (stopped() || replay_done) break;
    // The first open refused by a draining server (UNAVAILABLE, its message saying to
    // reconnect) is retried like a lost session. No server at all fails at once, as before.
    const bool first_open_refused =
        !reconnecting && !opened_here && !report.opened &&
        report.status.error_code() == grpc::StatusCode::UNAVAILABLE &&
        report.status.error_message().find("reconnect") != std::string::npos;
    if ((opened_here && (reconnect_asked ||
                         report.status.error_code() == grpc::StatusCode::UNAVAILABLE)) ||
        first_open_refused) {
      // The server asked for a reconnect (draining) or went away mid-replay.
      if (report.reconnects >= options.max_reconnects) break;
      ++report.reconnects;
      reconnecting = true;
      lost_at = Clock::now();
      std::fprintf(stderr, "rigloc-client: %s: %s; reconnecting (%zu)\n", options.vehicle.c_str(),
                   reconnect_asked ? report.closed.reason().c_str() : report.status.error_message().c_str(),
                   report.reconnects);
      report.has_closed = false;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    // A reconnect that did not open (the server, or the proxy's next replica, is not up yet):
    // try again until the reconnect timeout.
    if (reconnecting && !opened_here &&
        Seconds(Clock::now() - lost_at) < options.reconnect_timeout_s) {
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      continue;
    }
    break;
  }
  report.wall_s = Seconds(Clock::now() - wall_start);
  return report;
}

}  // namespace rigloc

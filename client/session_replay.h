// One vehicle's streaming session, replayed from a query traversal: per VIO motion (in time
// order) first the GPS fixes and then the frames up to its end time, paced at `speed` times real
// time. A reader thread collects the responses and times them. Used by `rigloc-client session`
// (one vehicle, files written) and `rigloc-client load` (many vehicles at once, a table).
#pragma once

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "core/eval/evaluation.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "rigloc/v1/rigloc.grpc.pb.h"

namespace rigloc {

// How a client reaches the server: plaintext, or TLS (the CA that signed the server's
// certificate, optionally a client certificate for mutual TLS) with an optional bearer token
// sent as `authorization: Bearer TOKEN` on every call (only over TLS).
struct ChannelSecurity {
  std::string ca_pem;    // empty: plaintext
  std::string cert_pem;  // client certificate (mutual TLS)
  std::string key_pem;
  std::string token;
  // The name the server's certificate must carry, when it is not the address's host (e.g. a
  // probe inside a pod reaching 127.0.0.1 with a certificate for the service's DNS name).
  std::string server_name;
};

// A channel to `address` with 64 MB messages. `own_connection`: a TCP connection of its own
// (gRPC otherwise shares one between channels with equal arguments), as a separate vehicle has.
std::shared_ptr<grpc::Channel> MakeChannel(const std::string& address, const ChannelSecurity& security,
                                           bool own_connection = false);

struct ReplayOptions {
  std::string vehicle = "vehicle-1";
  double speed = 10;               // times real time; 0 = as fast as possible
  size_t max_frames = 0;           // 0 = all
  bool gps = true;
  v1::LocalizationMode mode = v1::LOCALIZATION_MODE_UNSPECIFIED;
  bool resume = false;             // open without the rig
  size_t detach_after_frames = 0;  // end the stream without closing after N frames (0 = close)
  double linger_s = 0.5;           // wait for the last results before closing
  double start_delay_s = 0;        // wall-clock delay before the session opens
  // The stream's deadline: the replay's own duration (at `speed`) plus the linger plus this
  // many seconds, so that a server that stops answering ends the session with DEADLINE_EXCEEDED
  // instead of hanging the client.
  double slack_s = 30;
  bool verbose = false;            // every frame result on stderr
  // A server that closes an open session with `reconnect` (draining), becomes UNAVAILABLE, or
  // whose stream a proxy resets (UNKNOWN, INTERNAL: the replica behind it died; CANCELLED: its
  // shutdown cancelled the stream) is reconnected
  // to (the same address; behind a proxy, another replica), retrying for up to
  // reconnect_timeout_s, and the replay goes on from where it was, the VIO from the session's
  // SessionOpened.vio_until; at most max_reconnects times.
  size_t max_reconnects = 5;
  double reconnect_timeout_s = 30;
  // The region to open in (x-rigloc-region metadata, which a proxy routes by; docs/FORMATS.md,
  // "Regions"); empty: none (the proxy's default). A session closed with CLOSE_CODE_REGION is
  // reopened in the region it names.
  std::string region;
  std::function<void(size_t)> on_frame_sent;  // called with the frames sent so far
};

struct ReplayReport {
  grpc::Status status;
  bool opened = false;
  bool resumed = false;
  size_t frames_sent = 0;
  size_t vio_sent = 0;
  size_t gps_poses = 0;  // fused-pose answers that came from GPS (before tracking)
  size_t errors = 0;     // SessionError messages
  std::vector<double> vio_latency_ms;    // client round trip: VIO motion sent -> its fused pose
  std::vector<double> frame_latency_ms;  // frame sent -> its result (dropped frames have none)
  std::vector<StampedPose> fused;
  std::vector<StampedCovariance> fused_covariances;         // of the fused poses that state one
  std::vector<StampedPose> localizations;
  std::vector<StampedCovariance> localization_covariances;  // likewise
  std::vector<FrameStats> frame_stats;
  std::map<std::string, size_t> decisions;  // fusion decision name -> count
  size_t deferred_decisions = 0;  // decisions on frames that were ahead of the VIO
  size_t reconnects = 0;
  std::vector<std::string> regions;  // the regions it was sent to (CLOSE_CODE_REGION), in order
  std::string resumed_from;  // of the last resumed open: "memory" or "store"
  size_t vio_resent = 0;     // VIO motions sent again after a resume (SessionOpened.vio_until)
  // Per reconnect that opened again: wall seconds from the stream's loss to SessionOpened.
  std::vector<double> resume_s;
  double first_loss_t = -1;  // traversal time of the last VIO motion sent before the first loss
  bool has_closed = false;
  v1::SessionClosed closed;
  double wall_s = 0;
};

// The frames a replay sends: the first `max_frames` of the traversal (0 = all).
size_t FramesToReplay(const QueryTraversal& traversal, size_t max_frames);

// Runs the session to its end (or until `stop` becomes true). RPC failures are returned in
// `status`, never thrown.
ReplayReport ReplaySession(v1::Localization::Stub& stub, const QueryTraversal& traversal,
                           const ReplayOptions& options, const std::atomic<bool>* stop = nullptr);

}  // namespace rigloc

// SessionRegistry and Session without gRPC: a recording sink stands in for the stream.
#include <gtest/gtest.h>
#include <spdlog/spdlog.h>
#include <grpcpp/grpcpp.h>

#include <atomic>
#include <condition_variable>
#include <deque>
#include <fstream>
#include <functional>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <thread>

#include "core/map/map_file.h"
#include "proto/convert.h"
#include "server/credentials.h"
#include "server/session_registry.h"
#include "server/session_stream.h"
#include "tests/redis_process.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {

class RecordingSink : public ResponseSink {
 public:
  void Send(v1::SessionResponse response) override {
    std::lock_guard<std::mutex> lock(mutex_);
    responses_.push_back(std::move(response));
  }
  void End() override {
    std::lock_guard<std::mutex> lock(mutex_);
    ended_ = true;
  }
  std::vector<v1::SessionResponse> Of(v1::SessionResponse::MessageCase kind) {
    std::lock_guard<std::mutex> lock(mutex_);
    std::vector<v1::SessionResponse> out;
    for (const auto& response : responses_)
      if (response.message_case() == kind) out.push_back(response);
    return out;
  }
  bool ended() {
    std::lock_guard<std::mutex> lock(mutex_);
    return ended_;
  }

 private:
  std::mutex mutex_;
  std::vector<v1::SessionResponse> responses_;
  bool ended_ = false;
};

// Occupies a pool's worker (the only one, in the tests that use it) until Release, so that what
// is posted meanwhile waits.
class HeldWorker {
 public:
  explicit HeldWorker(WorkerPool& pool) : lock_(mutex_) {
    pool.Post([this] {
      held_ = true;
      std::lock_guard<std::mutex> wait(mutex_);
    });
    while (!held_) std::this_thread::yield();
  }
  ~HeldWorker() { Release(); }
  void Release() {
    if (lock_.owns_lock()) lock_.unlock();
  }

 private:
  std::mutex mutex_;
  std::unique_lock<std::mutex> lock_;
  std::atomic<bool> held_{false};
};

class SessionTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    // spdlog's registry is a function-local static inside its library, which TSan does not see
    // initialized; made here, before any thread logs (as the server's main does).
    spdlog::default_logger_raw();
    const Map& map = test::GetSmallWorld().map;
    maps_ = new MapStore(std::make_shared<const ServedMap>(
        std::shared_ptr<const Map>(&map, [](const Map*) {}), LocalizerOptions(), "small.rlm",
        "small", FileStamp(), 1));
  }
  static void TearDownTestSuite() { delete maps_; }

  // A session opened by a stream of its own (as SessionStream does).
  struct Opened : SessionRegistry::OpenResult {
    StreamId stream = 0;
  };
  static Opened Open(SessionRegistry& manager, const v1::OpenSession& request,
                     std::shared_ptr<ResponseSink> sink, const std::string& peer = "ipv4:127.0.0.1") {
    Opened opened;
    opened.stream = manager.NewStream();
    static_cast<SessionRegistry::OpenResult&>(opened) = manager.Open(request, peer, opened.stream, std::move(sink));
    return opened;
  }
  const QueryTraversal& Traversal() { return test::GetSmallWorld().world.queries[0].traversal; }
  v1::OpenSession OpenRequest(const std::string& vehicle) {
    v1::OpenSession open;
    open.set_vehicle_id(vehicle);
    ToProto(Traversal().rig, open.mutable_rig());
    return open;
  }
  v1::SessionRequest Vio(size_t k) {
    v1::SessionRequest request;
    ToProto(Traversal().vio[k], request.mutable_vio());
    return request;
  }
  v1::SessionRequest Frame(size_t i) {
    v1::SessionRequest request;
    ToProto(Traversal().frames[i], request.mutable_frame());
    return request;
  }
  // Streams VIO and frames up to `end_time` (frames after the VIO that reaches them).
  // `edit`, if given, changes each frame request before it is sent.
  void Stream(SessionRegistry& manager, const Opened& opened, size_t* next_vio,
              size_t* next_frame, double end_time, bool wait_each_frame,
              const std::function<void(v1::SessionRequest*)>& edit = nullptr) {
    const auto& traversal = Traversal();
    for (; *next_vio < traversal.vio.size() && traversal.vio[*next_vio].timestamp_curr <= end_time;
         ++*next_vio) {
      opened.session->Handle(opened.stream, Vio(*next_vio));
      while (*next_frame < traversal.frames.size() &&
             traversal.frames[*next_frame].timestamp <= traversal.vio[*next_vio].timestamp_curr + 1e-9) {
        v1::SessionRequest request = Frame((*next_frame)++);
        if (edit) edit(&request);
        opened.session->Handle(opened.stream, request);
        if (wait_each_frame) manager.WaitIdle();
      }
    }
  }

  static MapStore* maps_;
};
MapStore* SessionTest::maps_ = nullptr;

TEST_F(SessionTest, FusesAndReportsEveryFrameAndVioUpdate) {
  SessionRegistry manager(*maps_, SessionOptions());
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("car-1"), sink);
  ASSERT_TRUE(opened.session) << opened.error;
  EXPECT_FALSE(opened.resumed);
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 1e9, /*wait_each_frame=*/true);
  manager.Close(opened.session, opened.stream);
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFused).size(), Traversal().vio.size());
  const auto frames = sink->Of(v1::SessionResponse::kFrame);
  EXPECT_EQ(frames.size(), Traversal().frames.size());
  size_t accepted = 0;
  for (const auto& frame : frames) {
    accepted += frame.frame().fusion() == v1::FUSION_DECISION_ACCEPTED;
    // Every localized frame says how far to trust it (issue 22).
    if (frame.frame().localization().status() == v1::LOCALIZATION_STATUS_LOCALIZED) {
      EXPECT_EQ(frame.frame().localization().covariance_size(), 36);
      EXPECT_GT(frame.frame().localization().accuracy().horizontal_m(), 0.0);
    }
  }
  EXPECT_GE(accepted, frames.size() * 8 / 10);
  // The window's VIO estimates reach the client: the world's VIO overstates distances by 1 %.
  std::printf("last frame: vio_scale %.4f, yaw-rate bias %.4f deg/s\n", frames.back().frame().vio_scale(),
              frames.back().frame().vio_yaw_rate_bias_deg_per_s());
  EXPECT_NEAR(frames.back().frame().vio_scale(), 1 / 1.01, 0.005);
  EXPECT_LT(std::abs(frames.back().frame().vio_yaw_rate_bias_deg_per_s()), 0.5);
  // The gate states its decisions as Mahalanobis distances; fused poses carry a covariance.
  for (const auto& frame : frames)
    if (frame.frame().fusion() == v1::FUSION_DECISION_ACCEPTED && frame.frame().gate_threshold() > 0) {
      EXPECT_LE(frame.frame().gate_distance(), frame.frame().gate_threshold());
    }
  const auto fused = sink->Of(v1::SessionResponse::kFused);
  EXPECT_EQ(fused.back().fused().source(), v1::POSE_SOURCE_FUSED);
  size_t with_covariance = 0, from_window = 0;
  for (const auto& pose : fused) {
    if (pose.fused().source() != v1::POSE_SOURCE_FUSED) continue;
    ++from_window;
    with_covariance += pose.fused().covariance_size() == 36 && pose.fused().accuracy().horizontal_m() > 0;
  }
  EXPECT_EQ(with_covariance, from_window);
  const auto closed = sink->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().stats().frames_dropped(), 0u);
  EXPECT_EQ(manager.num_sessions(), 0u);
}

// Frames sent faster than they are localized replace the waiting one: drops, no queue.
TEST_F(SessionTest, FrameFloodIsDroppedNotQueued) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("flood"), sink);
  ASSERT_TRUE(opened.session);
  for (size_t k = 0; k < Traversal().vio.size(); ++k) opened.session->Handle(opened.stream, Vio(k));
  const size_t sent = 200;
  for (size_t i = 0; i < sent; ++i) opened.session->Handle(opened.stream, Frame(i % Traversal().frames.size()));
  manager.WaitIdle();
  const v1::SessionStats stats = opened.session->Stats();
  EXPECT_EQ(stats.frames_received(), sent);
  EXPECT_GT(stats.frames_dropped(), sent / 2);
  EXPECT_EQ(stats.frames_localized() + stats.frames_dropped(), sent);
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFrame).size(), stats.frames_localized());
}

TEST_F(SessionTest, ResumeKeepsTheFusionState) {
  SessionRegistry manager(*maps_, SessionOptions());
  auto first = std::make_shared<RecordingSink>();
  auto opened = Open(manager, OpenRequest("car-2"), first);
  ASSERT_TRUE(opened.session);
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 5.0, true);
  opened.session->Detach(opened.stream);
  EXPECT_EQ(manager.num_sessions(), 1u);
  // Reconnect without the rig: same session, still tracking.
  auto second = std::make_shared<RecordingSink>();
  v1::OpenSession resume;
  resume.set_vehicle_id("car-2");
  const auto resumed = Open(manager, resume, second);
  ASSERT_TRUE(resumed.session) << resumed.error;
  EXPECT_TRUE(resumed.resumed);
  EXPECT_EQ(resumed.session, opened.session);
  const auto opened_messages = second->Of(v1::SessionResponse::kOpened);
  ASSERT_EQ(opened_messages.size(), 1u);
  EXPECT_TRUE(opened_messages[0].opened().resumed());
  EXPECT_GT(opened_messages[0].opened().stats().frames_received(), 0u);
  resumed.session->Handle(resumed.stream, Vio(next_vio++));
  const auto fused = second->Of(v1::SessionResponse::kFused);
  ASSERT_EQ(fused.size(), 1u);
  EXPECT_EQ(fused[0].fused().source(), v1::POSE_SOURCE_FUSED);
  // A different rig for the same vehicle is refused while its session lives.
  v1::OpenSession other = OpenRequest("car-2");
  other.mutable_rig()->mutable_cameras(0)->set_width(321);
  const auto refused = Open(manager, other, std::make_shared<RecordingSink>());
  EXPECT_FALSE(refused.session);
  EXPECT_EQ(refused.error_code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(refused.error.find("open.rig differs"), std::string::npos) << refused.error;
  // Taking over an attached session ends the old connection.
  auto third = std::make_shared<RecordingSink>();
  ASSERT_TRUE(Open(manager, resume, third).session);
  EXPECT_TRUE(second->ended());
  EXPECT_EQ(second->Of(v1::SessionResponse::kClosed).size(), 1u);
}

TEST_F(SessionTest, IdleSessionsExpire) {
  SessionOptions options;
  options.idle_timeout_s = 5;
  SessionRegistry manager(*maps_, options);
  auto attached = std::make_shared<RecordingSink>();
  auto detached = std::make_shared<RecordingSink>();
  const auto a = Open(manager, OpenRequest("attached"), attached);
  const auto b = Open(manager, OpenRequest("detached"), detached);
  ASSERT_TRUE(a.session && b.session);
  b.session->Detach(b.stream);
  const auto now = std::chrono::steady_clock::now();
  EXPECT_EQ(manager.ExpireIdle(now + std::chrono::seconds(2)), 0u);
  EXPECT_EQ(manager.ExpireIdle(now + std::chrono::seconds(6)), 2u);
  EXPECT_EQ(manager.num_sessions(), 0u);
  EXPECT_TRUE(attached->ended());
  const auto closed = attached->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_NE(closed[0].closed().reason().find("expired"), std::string::npos);
  // The vehicle comes back later: a new session, not a resumed one.
  const auto again = Open(manager, OpenRequest("detached"), std::make_shared<RecordingSink>());
  ASSERT_TRUE(again.session);
  EXPECT_FALSE(again.resumed);
}

TEST_F(SessionTest, BadMessagesAreReportedAndTheSessionGoesOn) {
  SessionRegistry manager(*maps_, SessionOptions());
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("car-3"), sink);
  ASSERT_TRUE(opened.session);
  auto other_sink = std::make_shared<RecordingSink>();
  const auto other = Open(manager, OpenRequest("car-4"), other_sink);
  ASSERT_TRUE(other.session);

  std::vector<std::pair<v1::SessionRequest, std::string>> bad;
  v1::SessionRequest request = Frame(0);
  request.mutable_frame()->mutable_cameras()->RemoveLast();
  bad.push_back({request, "(frame t=0)"});
  request = Vio(0);
  request.mutable_vio()->set_timestamp_curr(request.vio().timestamp_prev());
  bad.push_back({request, "vio: timestamp_curr"});
  request = Vio(0);
  request.mutable_vio()->mutable_prev_rig_from_curr_rig()->mutable_translation()->set_x(NAN);
  bad.push_back({request, "vio.prev_rig_from_curr_rig"});
  request.Clear();
  request.mutable_gps()->set_timestamp(0);
  bad.push_back({request, "gps.prior is missing"});
  request.mutable_gps()->mutable_prior()->set_position_uncertainty_m(-3);
  bad.push_back({request, "gps.prior"});
  request.Clear();
  request.mutable_gps()->mutable_prior()->mutable_geodetic()->set_latitude_deg(95);
  bad.push_back({request, "latitude must be within"});
  request.Clear();
  request.mutable_gps()->mutable_prior();
  request.mutable_gps()->set_sigma_heading_deg(NAN);
  bad.push_back({request, "gps.sigma_heading_deg"});
  request.Clear();
  bad.push_back({request, "no message set"});
  request.Clear();
  *request.mutable_open() = OpenRequest("car-3");
  bad.push_back({request, "already open"});
  for (const auto& [message, fragment] : bad) opened.session->Handle(opened.stream, message);
  const auto errors = sink->Of(v1::SessionResponse::kError);
  ASSERT_EQ(errors.size(), bad.size());
  for (size_t k = 0; k < bad.size(); ++k)
    EXPECT_NE(errors[k].error().message().find(bad[k].second), std::string::npos)
        << "'" << errors[k].error().message() << "' lacks '" << bad[k].second << "'";
  // Out of order VIO after a good one.
  opened.session->Handle(opened.stream, Vio(1));
  opened.session->Handle(opened.stream, Vio(0));
  EXPECT_NE(sink->Of(v1::SessionResponse::kError).back().error().message().find("time order"),
            std::string::npos);
  // The session goes on; the other session saw nothing of it.
  opened.session->Handle(opened.stream, Vio(2));
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFused).size(), 2u);
  EXPECT_TRUE(other_sink->Of(v1::SessionResponse::kError).empty());
  EXPECT_EQ(opened.session->Stats().errors(), bad.size() + 1);
}

TEST_F(SessionTest, BadOpenRequestsAndTheSessionLimit) {
  SessionOptions options;
  options.max_sessions = 1;
  SessionRegistry manager(*maps_, options);
  v1::OpenSession open = OpenRequest("");
  auto result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_EQ(result.error_code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(result.error.find("vehicle_id"), std::string::npos);
  open = OpenRequest("x");
  open.clear_rig();
  result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_NE(result.error.find("open.rig is missing"), std::string::npos) << result.error;
  EXPECT_NE(result.error.find("has no session to resume (a detached one is kept 10 s"), std::string::npos)
      << result.error;
  open = OpenRequest("x");
  open.mutable_rig()->mutable_cameras(0)->set_model("NOPE");
  result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_NE(result.error.find("open.rig.cameras[0]"), std::string::npos) << result.error;
  open = OpenRequest("x");
  open.mutable_options()->set_mode(static_cast<v1::LocalizationMode>(99));
  result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_NE(result.error.find("open.options.mode 99"), std::string::npos) << result.error;
  ASSERT_TRUE(Open(manager, OpenRequest("first"), std::make_shared<RecordingSink>()).session);
  result = Open(manager, OpenRequest("second"), std::make_shared<RecordingSink>());
  EXPECT_EQ(result.error_code, grpc::StatusCode::RESOURCE_EXHAUSTED);
}

// A frame ahead of the VIO is held (DEFERRED). The VIO update that releases it only posts the
// decision to the session's strand: with the strand's worker held, the update returns and no
// decision has been made; once the worker runs, the decision (with its window solve) reaches
// the client as a DeferredDecision.
TEST_F(SessionTest, ReleasedDeferredFrameIsDecidedOnTheStrandAndReported) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("deferred"), sink);
  ASSERT_TRUE(opened.session) << opened.error;
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 4.0, /*wait_each_frame=*/true);
  ASSERT_GT(opened.session->Stats().fusion_accepted(), 0u) << "not tracking yet";
  // The next frame arrives before the VIO that reaches its time.
  ASSERT_LT(next_frame, Traversal().frames.size());
  const double frame_time = Traversal().frames[next_frame].timestamp;
  opened.session->Handle(opened.stream, Frame(next_frame));
  manager.WaitIdle();
  const auto frames = sink->Of(v1::SessionResponse::kFrame);
  ASSERT_FALSE(frames.empty());
  EXPECT_EQ(frames.back().frame().fusion(), v1::FUSION_DECISION_DEFERRED);
  // Hold the only worker, then send the VIO up to the frame.
  HeldWorker held(manager.pool());
  while (next_vio < Traversal().vio.size() &&
         Traversal().vio[next_vio].timestamp_prev < frame_time - 1e-9)
    opened.session->Handle(opened.stream, Vio(next_vio++));
  // Every VIO update was answered at once, the decision not yet made.
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFused).size(), next_vio);
  EXPECT_TRUE(sink->Of(v1::SessionResponse::kDeferred).empty());
  held.Release();
  manager.WaitIdle();
  const auto deferred = sink->Of(v1::SessionResponse::kDeferred);
  ASSERT_EQ(deferred.size(), 1u);
  EXPECT_DOUBLE_EQ(deferred[0].deferred().timestamp(), frame_time);
  EXPECT_EQ(deferred[0].deferred().fusion(), v1::FUSION_DECISION_ACCEPTED);
  EXPECT_GT(deferred[0].deferred().window_solve_ms(), 0);
  EXPECT_EQ(deferred[0].deferred().fused().source(), v1::POSE_SOURCE_FUSED);
  EXPECT_EQ(opened.session->Stats().deferred_released(), 1u);
}

// A stated exposure delay in a session (issue 22): with no twist in the frame the session takes
// the VIO's; each localization is moved to its frame's timestamp (the pose at the exposure kept
// beside it), is decided once the VIO reaches the timestamp plus the mean delay (a deferred
// decision stamped with the frame's timestamp), and the window tracks with it.
TEST_F(SessionTest, AStatedExposureDelayUsesTheVioTwistAndIsDecidedAtTheExposure) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("exposure"), sink);
  ASSERT_TRUE(opened.session) << opened.error;
  std::set<double> frame_times;
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 8.0, /*wait_each_frame=*/true, [&](v1::SessionRequest* request) {
    request->mutable_frame()->mutable_exposure()->set_delay_mean_s(0.02);
    request->mutable_frame()->mutable_exposure()->set_delay_sigma_s(0.01);
    frame_times.insert(request->frame().timestamp());
  });
  manager.WaitIdle();
  size_t moved = 0;
  for (const auto& response : sink->Of(v1::SessionResponse::kFrame)) {
    const auto& localization = response.frame().localization();
    if (localization.status() != v1::LOCALIZATION_STATUS_LOCALIZED) continue;
    ASSERT_TRUE(localization.has_world_from_rig_at_exposure()) << "t=" << localization.timestamp();
    const Rigid3d at_exposure = FromProto(localization.world_from_rig_at_exposure(), "at_exposure");
    const Rigid3d at_timestamp = FromProto(localization.world_from_rig(), "world_from_rig");
    // Moved back by 20 ms at the world's 10 m/s: about 0.2 m.
    EXPECT_NEAR((at_exposure.translation - at_timestamp.translation).norm(), 0.2, 0.03);
    EXPECT_GT(localization.accuracy().horizontal_m(), 0.05);  // 10 ms of spread: 0.1 m
    ++moved;
  }
  EXPECT_GT(moved, 4u);
  const auto deferred = sink->Of(v1::SessionResponse::kDeferred);
  ASSERT_FALSE(deferred.empty());
  for (const auto& decision : deferred) EXPECT_EQ(frame_times.count(decision.deferred().timestamp()), 1u);
  EXPECT_GT(opened.session->Stats().fusion_accepted(), 2u);
  const auto fused = sink->Of(v1::SessionResponse::kFused);
  ASSERT_FALSE(fused.empty());
  EXPECT_EQ(fused.back().fused().source(), v1::POSE_SOURCE_FUSED);
  EXPECT_EQ(fused.back().fused().covariance_size(), 36);
}

// Keypoints noisier than the inlier threshold allows for (2.5 px against 4 px): the localizer
// widens its refinement's inliers (LocalizerTest.NoisyKeypointsWidenTheRefinementsInliers), and
// the window node of an accepted frame takes that wider set, not the truncated inliers the
// response reports (a window fitted to those would understate its uncertainty, issue 22).
TEST_F(SessionTest, TheWindowTakesTheRefinementsWiderInliers) {
  SessionOptions options;
  options.threads = 1;
  options.fusion.window.max_observations_per_node = 100000;  // no subsampling: counts compare
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("noisy"), sink);
  ASSERT_TRUE(opened.session) << opened.error;
  std::mt19937_64 rng(test::TestSeed());
  std::normal_distribution<double> noise(0, 2.5);
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 10.0, /*wait_each_frame=*/true, [&](v1::SessionRequest* request) {
    for (auto& camera : *request->mutable_frame()->mutable_cameras())
      for (float& coordinate : *camera.mutable_keypoints()) coordinate += static_cast<float>(noise(rng));
  });
  manager.WaitIdle();
  std::map<double, uint32_t> inliers_at;  // an accepted frame's reported inliers, by timestamp
  for (const auto& response : sink->Of(v1::SessionResponse::kFrame))
    if (response.frame().fusion() == v1::FUSION_DECISION_ACCEPTED)
      inliers_at[response.frame().localization().timestamp()] = response.frame().localization().stats().num_inliers();
  const SessionSnapshot snapshot = opened.session->Snapshot();
  size_t compared = 0, wider = 0;
  for (const WindowNode& node : snapshot.back.window.nodes) {
    const auto it = inliers_at.find(node.timestamp);
    if (it == inliers_at.end()) continue;  // a node from a restart's gated localizations
    ++compared;
    EXPECT_GE(node.observations.size(), it->second) << "node t=" << node.timestamp;
    wider += node.observations.size() > it->second;
  }
  std::printf("%zu window nodes of accepted frames, %zu with more rays than the reported inliers\n", compared,
              wider);
  ASSERT_GE(compared, 3u);
  EXPECT_GT(wider, compared / 2);
}

// An open that is refused must not have evicted anyone: the victims are chosen first and
// evicted only when the open succeeds.
TEST_F(SessionTest, ARefusedOpenEvictsNobody) {
  SessionOptions options;
  options.max_sessions = 2;
  SessionRegistry manager(*maps_, options);
  const auto parked = Open(manager, OpenRequest("parked"), std::make_shared<RecordingSink>(), "ipv4:10.0.0.1");
  ASSERT_TRUE(parked.session);
  parked.session->Detach(parked.stream);
  ASSERT_TRUE(Open(manager, OpenRequest("driving"), std::make_shared<RecordingSink>(), "ipv4:10.0.0.2").session);
  v1::OpenSession no_rig;
  no_rig.set_vehicle_id("newcomer");
  const auto refused = Open(manager, no_rig, std::make_shared<RecordingSink>(), "ipv4:10.0.0.3");
  EXPECT_EQ(refused.error_code, grpc::StatusCode::INVALID_ARGUMENT);
  v1::OpenSession bad_rig = OpenRequest("newcomer");
  bad_rig.mutable_rig()->mutable_cameras(0)->clear_params();
  EXPECT_EQ(Open(manager, bad_rig, std::make_shared<RecordingSink>(), "ipv4:10.0.0.3").error_code,
            grpc::StatusCode::INVALID_ARGUMENT);
  v1::ServerStats stats;
  manager.AddServerStats(&stats);
  EXPECT_EQ(stats.sessions_evicted(), 0u);
  EXPECT_EQ(manager.num_sessions(), 2u);
  v1::OpenSession resume;
  resume.set_vehicle_id("parked");
  EXPECT_TRUE(Open(manager, resume, std::make_shared<RecordingSink>()).resumed);
}

// A held (deferred) localization is decided before a newer frame that was already queued on
// the strand when the VIO reached it: it is neither replaced by the newer one nor made stale.
TEST_F(SessionTest, AHeldLocalizationIsDecidedBeforeANewerQueuedFrame) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("ordered"), sink);
  ASSERT_TRUE(opened.session);
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 4.0, /*wait_each_frame=*/true);
  ASSERT_GT(opened.session->Stats().fusion_accepted(), 0u);
  ASSERT_LT(next_frame + 1, Traversal().frames.size());
  const double held_time = Traversal().frames[next_frame].timestamp;
  opened.session->Handle(opened.stream, Frame(next_frame));  // ahead of the VIO: held
  manager.WaitIdle();
  // Hold the worker; the next frame is queued, then the VIO reaches the held one.
  HeldWorker held(manager.pool());
  opened.session->Handle(opened.stream, Frame(next_frame + 1));
  while (next_vio < Traversal().vio.size() && Traversal().vio[next_vio].timestamp_prev < held_time - 1e-9)
    opened.session->Handle(opened.stream, Vio(next_vio++));
  held.Release();
  manager.WaitIdle();
  const auto deferred = sink->Of(v1::SessionResponse::kDeferred);
  ASSERT_EQ(deferred.size(), 1u);
  EXPECT_DOUBLE_EQ(deferred[0].deferred().timestamp(), held_time);
  EXPECT_EQ(deferred[0].deferred().fusion(), v1::FUSION_DECISION_ACCEPTED);
}

// A 1e9 m VIO motion (finite, so it passed the API's checks) used to make a predicted prior
// without bounds and a grid query that never ended; the worker was lost for good. Now the
// motion is refused naming the field, the session goes on, and another vehicle's frame is
// localized right after.
TEST_F(SessionTest, ImplausibleVioIsRefusedAndOtherVehiclesGoOn) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*maps_, options);
  auto sink = std::make_shared<RecordingSink>(), other_sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("jumpy"), sink);
  const auto other = Open(manager, OpenRequest("steady"), other_sink);
  ASSERT_TRUE(opened.session && other.session);
  size_t next_vio = 0, next_frame = 0;
  Stream(manager, opened, &next_vio, &next_frame, 3.0, /*wait_each_frame=*/true);
  ASSERT_GT(opened.session->Stats().fusion_accepted(), 0u);
  v1::SessionRequest jump = Vio(next_vio);
  jump.mutable_vio()->mutable_prev_rig_from_curr_rig()->mutable_translation()->set_x(1e9);
  opened.session->Handle(opened.stream, jump);
  const auto errors = sink->Of(v1::SessionResponse::kError);
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].error().message().find("vio.prev_rig_from_curr_rig.translation"), std::string::npos)
      << errors[0].error().message();
  EXPECT_NE(errors[0].error().message().find("max_vio_speed_mps"), std::string::npos);
  // The jumpy vehicle goes on, and so does the other one.
  Stream(manager, opened, &next_vio, &next_frame, 5.0, /*wait_each_frame=*/true);
  size_t other_vio = 0, other_frame = 0;
  Stream(manager, other, &other_vio, &other_frame, 2.0, /*wait_each_frame=*/true);
  EXPECT_GT(other_sink->Of(v1::SessionResponse::kFrame).size(), 0u);
  EXPECT_GT(opened.session->Stats().fusion_accepted(), 1u);
  EXPECT_EQ(opened.session->Stats().errors(), 1u);
}

// A stream that was taken over can no longer feed or close the vehicle's session.
TEST_F(SessionTest, TakenOverStreamIsRefused) {
  SessionRegistry manager(*maps_, SessionOptions());
  auto old_sink = std::make_shared<RecordingSink>(), new_sink = std::make_shared<RecordingSink>();
  const auto old_stream = Open(manager, OpenRequest("car-9"), old_sink);
  ASSERT_TRUE(old_stream.session);
  v1::OpenSession resume;
  resume.set_vehicle_id("car-9");
  const auto new_stream = Open(manager, resume, new_sink);
  ASSERT_TRUE(new_stream.session);
  EXPECT_TRUE(new_stream.resumed);
  EXPECT_TRUE(old_sink->ended());
  const auto closed = old_sink->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().code(), v1::CLOSE_CODE_TAKEN_OVER);
  EXPECT_FALSE(old_stream.session->Handle(old_stream.stream, Vio(0)));
  EXPECT_FALSE(manager.Close(old_stream.session, old_stream.stream));
  EXPECT_TRUE(old_sink->Of(v1::SessionResponse::kFused).empty());
  EXPECT_EQ(manager.num_sessions(), 1u);
  // The new stream owns it.
  EXPECT_TRUE(new_stream.session->Handle(new_stream.stream, Vio(0)));
  EXPECT_EQ(new_sink->Of(v1::SessionResponse::kFused).size(), 1u);
  EXPECT_EQ(new_stream.session->Stats().refused(), 2u);
  old_stream.session->Detach(old_stream.stream);  // the old stream's end does not detach it
  EXPECT_TRUE(new_stream.session->attached());
  EXPECT_TRUE(manager.Close(new_stream.session, new_stream.stream));
}

// One client opening and abandoning 1000 sessions used to fill the table until they expired.
// Abandoned (detached) sessions give up their slot to a new vehicle at once, expire after the
// detached timeout, and one peer cannot hold more than its share.
TEST_F(SessionTest, AbandonedSessionsDoNotKeepANewVehicleOut) {
  SessionOptions options;
  options.max_sessions = 1000;
  options.max_sessions_per_peer = 1000;
  options.detached_timeout_s = 2;
  SessionRegistry manager(*maps_, options);
  for (int k = 0; k < 1000; ++k) {
    const auto opened = Open(manager, OpenRequest("abandoned-" + std::to_string(k)),
                             std::make_shared<RecordingSink>(), "ipv4:10.0.0.1");
    ASSERT_TRUE(opened.session) << opened.error;
    opened.session->Detach(opened.stream);
  }
  EXPECT_EQ(manager.num_sessions(), 1000u);
  const auto fresh = Open(manager, OpenRequest("fresh"), std::make_shared<RecordingSink>(), "ipv4:10.0.0.2");
  ASSERT_TRUE(fresh.session) << fresh.error;
  v1::ServerStats stats;
  manager.AddServerStats(&stats);
  EXPECT_EQ(stats.sessions_evicted(), 1u);
  EXPECT_EQ(manager.num_sessions(), 1000u);
  // After the detached timeout the abandoned ones are gone; the attached one stays.
  EXPECT_EQ(manager.ExpireIdle(std::chrono::steady_clock::now() + std::chrono::seconds(3)), 999u);
  EXPECT_EQ(manager.num_sessions(), 1u);

  // Attached sessions of one peer: its share is capped, other peers still get in.
  SessionOptions per_peer;
  per_peer.max_sessions_per_peer = 3;
  SessionRegistry limited(*maps_, per_peer);
  for (int k = 0; k < 3; ++k)
    ASSERT_TRUE(Open(limited, OpenRequest("p" + std::to_string(k)), std::make_shared<RecordingSink>(),
                     "ipv4:10.0.0.1").session);
  const auto refused = Open(limited, OpenRequest("p3"), std::make_shared<RecordingSink>(), "ipv4:10.0.0.1");
  EXPECT_FALSE(refused.session);
  EXPECT_EQ(refused.error_code, grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_NE(refused.error.find("--max-sessions-per-peer"), std::string::npos) << refused.error;
  EXPECT_TRUE(Open(limited, OpenRequest("q0"), std::make_shared<RecordingSink>(), "ipv4:10.0.0.9").session);
}

// Draining: a frame in flight is finished and answered, then the session is closed with
// DRAINING and reconnect = true; new sessions are refused UNAVAILABLE.
TEST_F(SessionTest, DrainFinishesFramesThenClosesWithReconnect) {
  SessionRegistry manager(*maps_, SessionOptions());
  auto sink = std::make_shared<RecordingSink>();
  const auto opened = Open(manager, OpenRequest("drained"), sink);
  ASSERT_TRUE(opened.session);
  for (size_t k = 0; k < 10; ++k) opened.session->Handle(opened.stream, Vio(k));
  opened.session->Handle(opened.stream, Frame(0));
  manager.StartDrain();
  EXPECT_TRUE(manager.WaitDrained(std::chrono::steady_clock::now() + std::chrono::seconds(30)));
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFrame).size(), 1u);
  const auto closed = sink->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().code(), v1::CLOSE_CODE_DRAINING);
  EXPECT_TRUE(closed[0].closed().reconnect());
  EXPECT_TRUE(sink->ended());
  const auto refused = Open(manager, OpenRequest("late"), std::make_shared<RecordingSink>());
  EXPECT_EQ(refused.error_code, grpc::StatusCode::UNAVAILABLE);
  v1::ServerStats stats;
  manager.AddServerStats(&stats);
  EXPECT_EQ(stats.sessions_drained(), 1u);
  EXPECT_EQ(stats.session_totals().frames_localized(), 1u);
  EXPECT_FALSE(opened.session->Handle(opened.stream, Vio(10)));
}

// ---- Sessions in the session store (a real redis-server) ------------------------------------

SessionStoreOptions StoreOf(const test::RedisProcess& redis, const std::string& replica) {
  SessionStoreOptions options;
  options.address = redis.address();
  options.replica_id = replica;
  options.retry_s = 0.1;
  return options;
}

std::vector<std::pair<double, Rigid3d>> FusedPoses(RecordingSink& sink) {
  std::vector<std::pair<double, Rigid3d>> poses;
  for (const auto& response : sink.Of(v1::SessionResponse::kFused))
    if (response.fused().source() == v1::POSE_SOURCE_FUSED)
      poses.emplace_back(response.fused().timestamp(), FromProto(response.fused().world_from_rig(), "fused"));
  return poses;
}

// A vehicle drives on replica A, then reconnects to replica B (as after A's crash, through a
// proxy): B resumes it from the store, the client resends the VIO after vio_until, and the fused
// pose goes on from A's state, exactly as a replica that never lost the vehicle (a reference
// without a store, fed the same) computes it. A, which still held the vehicle, ends its session
// when its next write is refused.
TEST_F(SessionTest, AVehicleResumesOnAnotherReplicaFromTheStore) {
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore store_a(StoreOf(redis, "replica-a")), store_b(StoreOf(redis, "replica-b"));
  SessionRegistry a(*maps_, SessionOptions(), nullptr, &store_a);
  SessionRegistry b(*maps_, SessionOptions(), nullptr, &store_b);
  SessionRegistry reference(*maps_, SessionOptions());
  auto sink_a = std::make_shared<RecordingSink>(), sink_r = std::make_shared<RecordingSink>();
  const auto on_a = Open(a, OpenRequest("car-9"), sink_a);
  const auto on_r = Open(reference, OpenRequest("car-9"), sink_r);
  ASSERT_TRUE(on_a.session && on_r.session);
  EXPECT_EQ(sink_a->Of(v1::SessionResponse::kOpened)[0].opened().resumed_from(), "");
  size_t vio_a = 0, frame_a = 0, vio_r = 0, frame_r = 0;
  Stream(a, on_a, &vio_a, &frame_a, 6.0, true);
  Stream(reference, on_r, &vio_r, &frame_r, 6.0, true);
  ASSERT_TRUE(store_a.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  const v1::SessionStats stats_a = on_a.session->Stats();
  ASSERT_GT(stats_a.fusion_accepted(), 2u);
  // A and the reference agree bit for bit (the localizer is deterministic per frame).
  const auto fused_a = FusedPoses(*sink_a), fused_r = FusedPoses(*sink_r);
  ASSERT_EQ(fused_a.size(), fused_r.size());
  ASSERT_FALSE(fused_a.empty());
  EXPECT_TRUE(fused_a.back().second.translation == fused_r.back().second.translation);

  // The vehicle reconnects to B without its rig.
  auto sink_b = std::make_shared<RecordingSink>();
  v1::OpenSession resume;
  resume.set_vehicle_id("car-9");
  const auto on_b = Open(b, resume, sink_b);
  ASSERT_TRUE(on_b.session) << on_b.error;
  EXPECT_TRUE(on_b.resumed);
  const v1::SessionOpened opened = sink_b->Of(v1::SessionResponse::kOpened).at(0).opened();
  EXPECT_TRUE(opened.resumed());
  EXPECT_EQ(opened.resumed_from(), "store");
  EXPECT_TRUE(opened.note().empty()) << opened.note();
  EXPECT_EQ(opened.stats().fusion_accepted(), stats_a.fusion_accepted());
  EXPECT_EQ(opened.stats().frames_received(), stats_a.frames_received());
  // Its VIO ends at the last snapshot (the last localization), at or before what A received.
  ASSERT_GT(opened.vio_until(), 0);
  EXPECT_LE(opened.vio_until(), Traversal().vio[vio_a - 1].timestamp_curr + 1e-9);
  size_t vio_b = 0;
  while (Traversal().vio[vio_b].timestamp_curr <= opened.vio_until() + 1e-9) ++vio_b;
  EXPECT_LE(vio_b, vio_a);
  // The client resends the VIO after vio_until, then goes on; the reference gets the same.
  size_t frame_b = frame_a;
  Stream(b, on_b, &vio_b, &frame_b, 12.0, true);
  Stream(reference, on_r, &vio_r, &frame_r, 12.0, true);
  const auto fused_b = FusedPoses(*sink_b), fused_r2 = FusedPoses(*sink_r);
  ASSERT_FALSE(fused_b.empty());
  EXPECT_EQ(sink_b->Of(v1::SessionResponse::kFused).front().fused().source(), v1::POSE_SOURCE_FUSED);
  size_t compared = 0;
  for (const auto& [t, pose] : fused_b) {
    auto it = std::find_if(fused_r2.begin(), fused_r2.end(), [t = t](const auto& p) { return p.first == t; });
    if (it == fused_r2.end() || t <= fused_a.back().first) continue;  // resent: the reference has it once
    EXPECT_TRUE(pose.translation == it->second.translation && pose.rotation.coeffs() == it->second.rotation.coeffs())
        << "t=" << t << ": " << (pose.translation - it->second.translation).norm() << " m apart";
    ++compared;
  }
  EXPECT_GT(compared, 50u);
  EXPECT_GT(on_b.session->Stats().fusion_accepted(), stats_a.fusion_accepted() + 2);

  // A's session is stale: its next write is refused and it ends, saying where the vehicle went.
  Stream(a, on_a, &vio_a, &frame_a, 8.0, true);
  ASSERT_TRUE(store_a.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  const auto closed = sink_a->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().code(), v1::CLOSE_CODE_MOVED);
  EXPECT_NE(closed[0].closed().reason().find("replica-b"), std::string::npos) << closed[0].closed().reason();
  v1::ServerStats stats;
  a.AddServerStats(&stats);
  EXPECT_EQ(stats.sessions_moved(), 1u);
  v1::SessionStoreStats store_stats;
  store_a.AddStats(&store_stats);
  EXPECT_GE(store_stats.writes_refused(), 1u);
  // B's close deletes the stored session: a later open starts fresh.
  ASSERT_TRUE(b.Close(on_b.session, on_b.stream));
  ASSERT_TRUE(store_b.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  std::string error;
  EXPECT_FALSE(store_b.Load("car-9", &error));
}

// A stored snapshot that is corrupted, from another format version or another map frame is
// refused: the session starts fresh and SessionOpened says why; without a rig the open is
// refused naming the reason. With Redis away, sessions open in memory and say so.
TEST_F(SessionTest, ABadStoredSessionStartsFreshAndSaysWhy) {
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  SessionStore store(StoreOf(redis, "replica-a"));
  SessionRegistry registry(*maps_, SessionOptions(), nullptr, &store);
  std::string error;
  const auto generation = store.Acquire("car-3", &error);
  ASSERT_TRUE(generation) << error;
  store.Save("car-3", *generation, std::string("RLSS\x01\0\0\0\0\0\0\0garbage that fails its CRC", 38));
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  v1::OpenSession resume;
  resume.set_vehicle_id("car-3");
  const auto without_rig = Open(registry, resume, std::make_shared<RecordingSink>());
  EXPECT_FALSE(without_rig.session);
  EXPECT_EQ(without_rig.error_code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(without_rig.error.find("open.rig is missing"), std::string::npos) << without_rig.error;
  EXPECT_NE(without_rig.error.find("CRC-32 mismatch"), std::string::npos) << without_rig.error;
  auto sink = std::make_shared<RecordingSink>();
  const auto fresh = Open(registry, OpenRequest("car-3"), sink);
  ASSERT_TRUE(fresh.session) << fresh.error;
  EXPECT_FALSE(fresh.resumed);
  const v1::SessionOpened opened = sink->Of(v1::SessionResponse::kOpened).at(0).opened();
  EXPECT_NE(opened.note().find("not resumed"), std::string::npos) << opened.note();
  EXPECT_NE(opened.note().find("starts fresh"), std::string::npos) << opened.note();
  v1::SessionStoreStats stats;
  store.AddStats(&stats);
  EXPECT_EQ(stats.snapshots_refused(), 2u);

  // A snapshot written on a map in another frame.
  SessionSnapshot snapshot = fresh.session->Snapshot();
  snapshot.map_frame = "another frame";
  snapshot.vehicle_id = "car-4";
  const auto generation2 = store.Acquire("car-4", &error);
  EncodedSnapshot encoded = EncodeSessionSnapshot(snapshot);
  std::vector<std::string> ids;
  for (const auto& [node, blob] : encoded.nodes) ids.push_back(node);
  store.Save("car-4", *generation2, encoded.bytes, encoded.nodes, ids);
  ASSERT_TRUE(store.Flush(std::chrono::steady_clock::now() + std::chrono::seconds(5)));
  auto sink4 = std::make_shared<RecordingSink>();
  ASSERT_TRUE(Open(registry, OpenRequest("car-4"), sink4).session);
  EXPECT_NE(sink4->Of(v1::SessionResponse::kOpened).at(0).opened().note().find("another frame"), std::string::npos);

  // Redis away: the open is in memory, says so, and the session works.
  redis.Kill();
  auto sink5 = std::make_shared<RecordingSink>();
  const auto in_memory = Open(registry, OpenRequest("car-5"), sink5);
  ASSERT_TRUE(in_memory.session) << in_memory.error;
  EXPECT_NE(sink5->Of(v1::SessionResponse::kOpened).at(0).opened().note().find("unreachable"), std::string::npos);
  size_t next_vio = 0, next_frame = 0;
  Stream(registry, in_memory, &next_vio, &next_frame, 3.0, true);
  EXPECT_GT(in_memory.session->Stats().fusion_accepted(), 0u);
  EXPECT_FALSE(store.up());
}

// The watchdog turns health off while a localization runs past its budget, and on again after.
TEST_F(SessionTest, WatchdogReportsOverdueLocalizations) {
  SessionOptions options;
  options.localization_budget_s = 1;
  SessionRegistry manager(*maps_, options);
  std::vector<bool> calls;
  manager.SetStallCallback([&](bool stalled) { calls.push_back(stalled); });
  const auto now = std::chrono::steady_clock::now();
  manager.CheckWatchdog(now);
  EXPECT_TRUE(calls.empty());
  const uint64_t task = manager.watchdog().Start("session 'slow' frame t=1");
  manager.CheckWatchdog(now + std::chrono::milliseconds(500));
  EXPECT_TRUE(calls.empty());
  manager.CheckWatchdog(now + std::chrono::seconds(2));
  manager.CheckWatchdog(now + std::chrono::seconds(3));  // still stalled: no second call
  ASSERT_EQ(calls.size(), 1u);
  EXPECT_TRUE(calls[0]);
  manager.watchdog().Finish(task);
  manager.CheckWatchdog(now + std::chrono::seconds(4));
  ASSERT_EQ(calls.size(), 2u);
  EXPECT_FALSE(calls[1]);
  v1::ServerStats stats;
  manager.AddServerStats(&stats);
  EXPECT_EQ(stats.localizations_overdue(), 1u);
  manager.SetStallCallback(nullptr);
}

// The transport's finish state machine against a writer that records what gRPC would be asked.
class RecordingWriter : public StreamWriter {
 public:
  void StartWrite(const grpc::ByteBuffer* message) override {
    std::vector<grpc::Slice> slices;
    (void)message->Dump(&slices);
    std::string bytes;
    for (const auto& slice : slices) bytes.append(reinterpret_cast<const char*>(slice.begin()), slice.size());
    v1::SessionResponse response;
    response.ParseFromString(bytes);
    writes.push_back(response);
  }
  void Finish(const grpc::Status& status) override { finishes.push_back(status); }
  void StartFinishGrace() override {
    ++graces;
    if (during_grace) during_grace();
    finishes_during_grace += finishes.size();
  }
  void StartStallTimer() override { ++stall_timers; }
  void Cancel() override {
    ++cancels;
    if (during_cancel) during_cancel();
    finishes_during_cancel += finishes.size();
  }
  std::vector<v1::SessionResponse> writes;
  std::vector<grpc::Status> finishes;
  int graces = 0;
  int stall_timers = 0;
  int cancels = 0;
  std::function<void()> during_cancel;  // e.g. the failed write's completion, inline
  size_t finishes_during_cancel = 0;
  std::function<void()> during_grace;  // e.g. the half-close arriving on another thread
  size_t finishes_during_grace = 0;
};

v1::SessionResponse FusedAt(double t) {
  v1::SessionResponse response;
  response.mutable_fused()->set_timestamp(t);
  return response;
}

TEST(SessionSinkTest, FinishOnceAfterTheQueueWhateverTheOrder) {
  {  // Finish requested while writing: after the queued writes and the half-close, exactly once.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.Send(FusedAt(2));
    sink.End();
    EXPECT_EQ(writer.writes.size(), 1u);
    EXPECT_TRUE(writer.finishes.empty());
    sink.WriteDone(true);
    sink.WriteDone(true);
    ASSERT_EQ(writer.writes.size(), 2u);
    EXPECT_TRUE(writer.finishes.empty());  // the client has not half-closed
    EXPECT_EQ(writer.graces, 1);
    sink.ReadClosed();
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_TRUE(writer.finishes[0].ok());
    sink.RequestFinish(grpc::Status(grpc::StatusCode::INTERNAL, "again"));
    sink.Send(FusedAt(3));
    EXPECT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.writes.size(), 2u);
  }
  {  // The read side ended, then the write in flight failed (the old hang): Finish still runs.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.Send(FusedAt(2));
    sink.RequestFinish(grpc::Status::OK);
    sink.WriteDone(false);
    EXPECT_EQ(writer.writes.size(), 1u);  // nothing more written on a broken call
    ASSERT_EQ(writer.finishes.size(), 1u);
  }
  {  // The write failed first, then the read side ended: one Finish, at the failed write.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.WriteDone(false);
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.finishes[0].error_code(), grpc::StatusCode::CANCELLED);
    sink.RequestFinish(grpc::Status::OK);
    sink.Send(FusedAt(2));
    EXPECT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.writes.size(), 1u);
  }
  {  // Nothing in flight, the client half-closed: Finish at once; after Detach (OnDone)
     // nothing reaches the writer.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.ReadClosed();
    sink.RequestFinish(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "bad"));
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.graces, 0);
    sink.Detach();
    sink.Send(FusedAt(1));
    EXPECT_TRUE(writer.writes.empty());
  }
}

// A finish due while the client still sends (a protocol error, `close` before the half-close,
// the session sent on or taken over) waits for the half-close, at most the grace, and keeps
// its status; a read being started holds the Finish back until it is started; no read starts
// once finished.
TEST(SessionSinkTest, AFinishWaitsForTheHalfCloseAtMostTheGrace) {
  {  // The half-close comes: Finish with the status asked first.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.RequestFinish(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION, "first request"));
    EXPECT_TRUE(writer.finishes.empty());
    EXPECT_EQ(writer.graces, 1);
    EXPECT_TRUE(sink.BeginRead());  // requests still arriving are read (and discarded)
    sink.ReadStarted();
    sink.RequestFinish(grpc::Status::OK);  // (the half-close's own request)
    sink.ReadClosed();
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.finishes[0].error_code(), grpc::StatusCode::FAILED_PRECONDITION);
    EXPECT_EQ(writer.graces, 1);
    EXPECT_FALSE(sink.BeginRead());
  }
  {  // No half-close: Finish when the grace is over.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.End();
    sink.RequestFinish(grpc::Status::OK);
    EXPECT_EQ(writer.graces, 1);
    EXPECT_TRUE(writer.finishes.empty());
    sink.GraceOver();
    ASSERT_EQ(writer.finishes.size(), 1u);
    sink.ReadClosed();  // (the cancelled read's OnReadDone)
    EXPECT_EQ(writer.finishes.size(), 1u);
  }
  {  // The grace ends while a read is being started: Finish after it is started.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.End();
    ASSERT_TRUE(sink.BeginRead());
    sink.GraceOver();
    EXPECT_TRUE(writer.finishes.empty());
    sink.ReadStarted();
    EXPECT_EQ(writer.finishes.size(), 1u);
  }
  {  // A failed write (the call is cancelled) finishes at once, half-close or not.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.End();
    sink.WriteDone(false);
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.graces, 0);
  }
  {  // The half-close while the grace is being armed: Finish after the arming returned (the
     // reactor is in use until then; Finish may end it at once).
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    writer.during_grace = [&] { sink.ReadClosed(); };
    sink.End();
    EXPECT_EQ(writer.finishes_during_grace, 0u);
    ASSERT_EQ(writer.finishes.size(), 1u);
  }
  {  // The grace starts only when the queue is written.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.End();
    EXPECT_EQ(writer.graces, 0);
    sink.WriteDone(true);
    EXPECT_EQ(writer.graces, 1);
    EXPECT_TRUE(writer.finishes.empty());
  }
}

// A client that does not read its responses: once the finish is due with a write in flight, the
// stall timer runs; when it is over with a write still in flight, the call is cancelled and
// finished CANCELLED when the write fails. A client that took its responses is not cancelled.
TEST(SessionSinkTest, AClientThatDoesNotReadIsCancelledAfterTheStallTimer) {
  {
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));  // in flight, never completed: the client does not read
    sink.Send(FusedAt(2));
    EXPECT_EQ(writer.stall_timers, 0);  // no finish due yet: a slow client is not timed
    sink.End();
    EXPECT_EQ(writer.stall_timers, 1);
    EXPECT_EQ(writer.graces, 0);
    sink.RequestFinish(grpc::Status::OK);
    EXPECT_EQ(writer.stall_timers, 1);  // once per stream
    // The failed write's completion inline in the cancel (gRPC may run it on this thread):
    // Finish only after Cancel returned.
    writer.during_cancel = [&] { sink.WriteDone(false); };
    sink.WriteStalled();
    EXPECT_EQ(writer.cancels, 1);
    EXPECT_EQ(writer.finishes_during_cancel, 0u);
    ASSERT_EQ(writer.finishes.size(), 1u);
    EXPECT_EQ(writer.finishes[0].error_code(), grpc::StatusCode::CANCELLED);
    EXPECT_NE(writer.finishes[0].error_message().find("did not take its responses"), std::string::npos);
    EXPECT_EQ(writer.writes.size(), 1u);
    sink.WriteStalled();  // (late: nothing more)
    EXPECT_EQ(writer.cancels, 1);
  }
  {  // The client reads: its writes complete, the stall timer's end changes nothing.
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.End();
    EXPECT_EQ(writer.stall_timers, 1);
    sink.WriteDone(true);
    sink.ReadClosed();
    ASSERT_EQ(writer.finishes.size(), 1u);
    sink.WriteStalled();
    EXPECT_EQ(writer.cancels, 0);
  }
  {  // Reading, but the half-close not yet come when the timer ends: not cancelled (the grace
     // bounds that).
    RecordingWriter writer;
    SessionSink sink(&writer, 16);
    sink.Send(FusedAt(1));
    sink.End();
    sink.WriteDone(true);
    EXPECT_EQ(writer.graces, 1);
    sink.WriteStalled();
    EXPECT_EQ(writer.cancels, 0);
    sink.GraceOver();
    EXPECT_EQ(writer.finishes.size(), 1u);
  }
}

TEST(SessionSinkTest, FullQueueDropsTheOldestQueuedFusedPoseNeverTheOneInFlight) {
  RecordingWriter writer;
  SessionSink sink(&writer, 3);
  sink.Send(FusedAt(1));  // in flight
  v1::SessionResponse frame;
  frame.mutable_frame()->mutable_localization()->set_timestamp(9);
  sink.Send(FusedAt(2));
  sink.Send(frame);
  sink.Send(FusedAt(3));
  sink.Send(FusedAt(4));  // full: FusedAt(2) goes
  EXPECT_EQ(sink.dropped(), 1u);
  for (int k = 0; k < 4; ++k) sink.WriteDone(true);
  ASSERT_EQ(writer.writes.size(), 4u);
  EXPECT_EQ(writer.writes[0].fused().timestamp(), 1);
  EXPECT_TRUE(writer.writes[1].has_frame());
  EXPECT_EQ(writer.writes[2].fused().timestamp(), 3);
  EXPECT_EQ(writer.writes[3].fused().timestamp(), 4);
}

// Stream threads, strand workers and the reaper at once (the server's threads without gRPC, so
// that ThreadSanitizer sees every access; docs/ARCHITECTURE.md): four "streams" feed vehicles
// that two of them share (take-overs), detach, resume and close, while a fifth thread expires
// and reads statistics; then a drain. Every open is answered, every session ends exactly once.
TEST_F(SessionTest, ConcurrentStreamsTakeOversAndTheReaper) {
  SessionOptions options;
  options.threads = 2;
  options.idle_timeout_s = 0.05;
  options.detached_timeout_s = 0.02;
  SessionRegistry manager(*maps_, options);
  std::atomic<bool> stop{false};
  std::atomic<size_t> opens{0};
  std::vector<std::shared_ptr<RecordingSink>> sinks[4];
  std::vector<std::thread> streams;
  for (int t = 0; t < 4; ++t)
    streams.emplace_back([&, t] {
      for (int round = 0; round < 12; ++round) {
        auto sink = std::make_shared<RecordingSink>();
        sinks[t].push_back(sink);
        const std::string vehicle = "car-" + std::to_string(t % 3);  // cars 0 and 1 shared
        const auto opened = Open(manager, OpenRequest(vehicle), sink);
        if (!opened.session) continue;
        ++opens;
        for (size_t k = 0; k < 40; ++k) {
          opened.session->Handle(opened.stream, Vio((round * 40 + k) % Traversal().vio.size()));
          if (k % 10 == 0) opened.session->Handle(opened.stream, Frame(k / 10 % Traversal().frames.size()));
        }
        if (round % 3 == 0) manager.Close(opened.session, opened.stream);
        else opened.session->Detach(opened.stream);
      }
    });
  std::thread reaper([&] {
    while (!stop) {
      manager.ExpireIdle(std::chrono::steady_clock::now());
      v1::ServerStats stats;
      manager.AddServerStats(&stats);
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  });
  for (auto& stream : streams) stream.join();
  stop = true;
  reaper.join();
  manager.StartDrain();
  EXPECT_TRUE(manager.WaitDrained(std::chrono::steady_clock::now() + std::chrono::seconds(60)));
  v1::ServerStats stats;
  manager.AddServerStats(&stats);
  EXPECT_EQ(stats.sessions_opened() + stats.sessions_resumed(), opens.load());
  for (const auto& per_stream : sinks)
    for (const auto& sink : per_stream) {
      EXPECT_EQ(sink->Of(v1::SessionResponse::kOpened).size(), 1u);
      EXPECT_LE(sink->Of(v1::SessionResponse::kClosed).size(), 1u);
    }
}

// The sink with writes completed on another thread (as gRPC's callback threads do) while
// several threads send and one requests the finish: every response is written once, in order
// per sender, and Finish comes exactly once, after the last write.
TEST(SessionSinkTest, ConcurrentSendersAndAsynchronousWriteCompletions) {
  class AsyncWriter : public StreamWriter {
   public:
    void StartWrite(const grpc::ByteBuffer* message) override {
      std::lock_guard<std::mutex> lock(mutex);
      pending.push_back(message);
      ready.notify_one();
    }
    void Finish(const grpc::Status&) override { ++finishes; }
    void StartFinishGrace() override { ++graces; }
    void StartStallTimer() override {}
    void Cancel() override {}
    std::mutex mutex;
    std::condition_variable ready;
    std::deque<const grpc::ByteBuffer*> pending;
    std::atomic<int> finishes{0}, graces{0};
    std::atomic<size_t> written{0};
  } writer;
  SessionSink sink(&writer, 100000);
  std::atomic<bool> done{false};
  std::thread completions([&] {
    while (true) {
      std::unique_lock<std::mutex> lock(writer.mutex);
      writer.ready.wait_for(lock, std::chrono::milliseconds(5), [&] { return !writer.pending.empty(); });
      if (writer.pending.empty()) {
        if (done && writer.finishes > 0) return;
        continue;
      }
      writer.pending.pop_front();
      lock.unlock();
      ++writer.written;
      sink.WriteDone(true);
    }
  });
  std::vector<std::thread> senders;
  for (int t = 0; t < 3; ++t)
    senders.emplace_back([&, t] {
      for (int k = 0; k < 500; ++k) sink.Send(FusedAt(t * 1000 + k));
    });
  std::thread half_close([&] { sink.ReadClosed(); });  // the client's, at any point
  for (auto& sender : senders) sender.join();
  sink.End();
  half_close.join();
  done = true;
  completions.join();
  EXPECT_EQ(writer.written, 1500u);
  EXPECT_EQ(writer.finishes, 1);
  EXPECT_EQ(sink.dropped(), 0u);
}

// The tokens file: hashes only, roles, vehicle lists; every malformed line named with its number.
TEST(CredentialsTest, TokensFileIsCheckedLineByLine) {
  const std::string dir = test::MakeTempDir("credentials");
  const std::string path = dir + "/tokens";
  const std::string car = NewToken(), boss = NewToken();
  EXPECT_EQ(car.size(), 4u + 64u);
  EXPECT_NE(car, boss);
  AppendCredentialLine(path, "# fleet A");
  AppendCredentialLine(path, CredentialLine(car, Role::kVehicle, {"car-1", "car-2"}, "fleet-a"));
  AppendCredentialLine(path, CredentialLine(boss, Role::kOperator, {"*"}, ""));
  const CredentialStore store = CredentialStore::Load(path);
  ASSERT_EQ(store.size(), 2u);
  const Credential* vehicle = store.Find(car);
  ASSERT_NE(vehicle, nullptr);
  EXPECT_EQ(vehicle->name, "fleet-a");
  EXPECT_EQ(vehicle->role, Role::kVehicle);
  EXPECT_TRUE(vehicle->MayActFor("car-2"));
  EXPECT_FALSE(vehicle->MayActFor("car-3"));
  ASSERT_NE(store.Find(boss), nullptr);
  EXPECT_TRUE(store.Find(boss)->MayActFor("anything"));
  EXPECT_EQ(store.Find(car + "x"), nullptr);
  // Authenticator: Bearer form, unknown tokens, no token.
  Authenticator authenticator(path, /*certificate_identity=*/false);
  EXPECT_TRUE(authenticator.Authenticate("Bearer " + car, "").ok);
  EXPECT_EQ(authenticator.Authenticate("Basic " + car, "").error, "the authorization metadata must be 'Bearer <token>'");
  EXPECT_EQ(authenticator.Authenticate("Bearer nope", "").error, "unknown token");
  EXPECT_FALSE(authenticator.Authenticate("", "car-1").ok);  // certificates do not count here
  Authenticator mtls("", /*certificate_identity=*/true);
  const auto by_certificate = mtls.Authenticate("", "car-7");
  ASSERT_TRUE(by_certificate.ok);
  EXPECT_TRUE(by_certificate.credential.MayActFor("car-7"));
  EXPECT_FALSE(by_certificate.credential.MayActFor("car-8"));
  // Malformed files.
  const std::vector<std::pair<std::string, std::string>> bad = {
      {"sha256:abc vehicle car-1", "tokens:1: the first field must be sha256: and 64 lowercase hex digits"},
      {"sha256:" + std::string(64, 'a') + " admin car-1", "tokens:1: role 'admin'"},
      {"sha256:" + std::string(64, 'a') + " vehicle", "tokens:1: expected 'sha256:<hex>"},
      {"sha256:" + std::string(64, 'a') + " vehicle car-1\nsha256:" + std::string(64, 'a') + " vehicle car-2",
       "tokens:2: the same token appears twice"},
  };
  for (const auto& [text, fragment] : bad) {
    std::ofstream(path) << text << "\n";
    test::ExpectInputError([&] { CredentialStore::Load(path); }, {fragment});
  }
  // A reload that fails keeps the old credentials.
  std::ofstream(path) << CredentialLine(car, Role::kVehicle, {"car-1"}, "") << "\n";
  Authenticator reloading(path, false);
  std::ofstream(path) << "garbage\n";
  EXPECT_TRUE(reloading.Reload().has_value());
  EXPECT_TRUE(reloading.Authenticate("Bearer " + car, "").ok);
  test::ExpectInputError([&] { CredentialLine(car, Role::kVehicle, {"car 1"}, ""); }, {"is not a vehicle id"});
}

TEST(SessionIdTest, VehicleIdsAndPeers) {
  test::ExpectInputError([] { CheckVehicleId("", "open.vehicle_id"); }, {"open.vehicle_id", "1..128"});
  test::ExpectInputError([] { CheckVehicleId("car\n[error] forged", "open.vehicle_id"); },
                   {"character 3 (code 10)"});
  test::ExpectInputError([] { CheckVehicleId(std::string(129, 'a'), "open.vehicle_id"); }, {"got 129"});
  CheckVehicleId("fleet-7/car_12.a", "open.vehicle_id");
  EXPECT_EQ(PeerAddress("ipv4:10.0.0.7:51234"), "ipv4:10.0.0.7");
  EXPECT_EQ(PeerAddress("ipv6:[::1]:5000"), "ipv6:[::1]");
  EXPECT_EQ(PeerAddress("unix:/tmp/socket"), "unix:/tmp/socket");
}

TEST(SessionOptionsTest, InvalidOptionsAreNamed) {
  SessionOptions options;
  options.threads = 0;
  std::string error;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("threads = 0"), std::string::npos) << error;
  options = SessionOptions();
  options.fusion.window.window_size = 0;
  EXPECT_FALSE(options.IsValid(&error));
  EXPECT_NE(error.find("window_size = 0"), std::string::npos) << error;
}

}  // namespace
}  // namespace rigloc

namespace rigloc {
namespace {

// A session lives in the frame of the map it was opened on: once a map in another frame is
// served, its next frame ends it with CLOSE_CODE_MAP_CHANGED (reconnect) instead of being
// localized on the new map with priors and a window in the old frame; a map in the same frame
// changes nothing.
TEST(SessionMapChangeTest, AnotherFrameEndsTheSessionAtItsNextFrame) {
  const auto& small = test::GetSmallWorld();
  auto served = [&](const std::string& origin) {
    auto map = std::make_shared<Map>(DeserializeMap(SerializeMap(small.map), "a copy"));
    map->metadata["geo.origin"] = origin;
    return std::make_shared<const ServedMap>(map, LocalizerOptions(), "m.rlm", origin, FileStamp(), 1);
  };
  MapStore maps(served("1.3 103.8 10"));
  SessionRegistry registry(maps, SessionOptions());
  const auto& traversal = small.world.queries[0].traversal;
  v1::OpenSession open;
  open.set_vehicle_id("car-1");
  ToProto(traversal.rig, open.mutable_rig());
  auto sink = std::make_shared<RecordingSink>();
  const StreamId stream = registry.NewStream();
  const auto opened = registry.Open(open, "ipv4:127.0.0.1", stream, sink);
  ASSERT_TRUE(opened.session) << opened.error;
  v1::SessionRequest frame;
  ToProto(traversal.frames[0], frame.mutable_frame());
  maps.Swap(served("1.3 103.8 10"));  // the same frame: goes on
  EXPECT_TRUE(opened.session->Handle(stream, frame));
  registry.WaitIdle();
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFrame).size(), 1u);
  EXPECT_TRUE(sink->Of(v1::SessionResponse::kClosed).empty());
  maps.Swap(served("47.1 8.5 400"));  // another frame
  ToProto(traversal.frames[1], frame.mutable_frame());
  opened.session->Handle(stream, frame);
  registry.WaitIdle();
  EXPECT_EQ(sink->Of(v1::SessionResponse::kFrame).size(), 1u) << "localized on the new map";
  const auto closed = sink->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().code(), v1::CLOSE_CODE_MAP_CHANGED);
  EXPECT_TRUE(closed[0].closed().reconnect());
}

}  // namespace
}  // namespace rigloc

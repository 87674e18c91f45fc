// SessionRegistry and Session without gRPC: a recording sink stands in for the stream.
#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>

#include <thread>

#include "core/map/map_file.h"
#include "proto/convert.h"
#include "server/session_registry.h"
#include "tests/test_support.h"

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

class SessionTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    localizer_ = new Localizer(test::GetSmallWorld().map, LocalizerOptions());
  }
  static void TearDownTestSuite() { delete localizer_; }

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
  void Stream(SessionRegistry& manager, const Opened& opened, size_t* next_vio,
              size_t* next_frame, double end_time, bool wait_each_frame) {
    const auto& traversal = Traversal();
    for (; *next_vio < traversal.vio.size() && traversal.vio[*next_vio].timestamp_curr <= end_time;
         ++*next_vio) {
      opened.session->Handle(opened.stream, Vio(*next_vio));
      while (*next_frame < traversal.frames.size() &&
             traversal.frames[*next_frame].timestamp <= traversal.vio[*next_vio].timestamp_curr + 1e-9) {
        opened.session->Handle(opened.stream, Frame((*next_frame)++));
        if (wait_each_frame) manager.WaitIdle();
      }
    }
  }

  static Localizer* localizer_;
};
Localizer* SessionTest::localizer_ = nullptr;

TEST_F(SessionTest, FusesAndReportsEveryFrameAndVioUpdate) {
  SessionRegistry manager(*localizer_, std::nullopt, SessionOptions());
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
  for (const auto& frame : frames)
    accepted += frame.frame().fusion() == v1::FUSION_DECISION_ACCEPTED;
  EXPECT_GE(accepted, frames.size() * 8 / 10);
  // The window's VIO estimates reach the client: the world's VIO overstates distances by 1 %.
  std::printf("last frame: vio_scale %.4f, yaw-rate bias %.4f deg/s\n", frames.back().frame().vio_scale(),
              frames.back().frame().vio_yaw_rate_bias_deg_per_s());
  EXPECT_NEAR(frames.back().frame().vio_scale(), 1 / 1.01, 0.005);
  EXPECT_LT(std::abs(frames.back().frame().vio_yaw_rate_bias_deg_per_s()), 0.5);
  const auto fused = sink->Of(v1::SessionResponse::kFused);
  EXPECT_EQ(fused.back().fused().source(), v1::POSE_SOURCE_FUSED);
  const auto closed = sink->Of(v1::SessionResponse::kClosed);
  ASSERT_EQ(closed.size(), 1u);
  EXPECT_EQ(closed[0].closed().stats().frames_dropped(), 0u);
  EXPECT_EQ(manager.num_sessions(), 0u);
}

// Frames sent faster than they are localized replace the waiting one: drops, no queue.
TEST_F(SessionTest, FrameFloodIsDroppedNotQueued) {
  SessionOptions options;
  options.threads = 1;
  SessionRegistry manager(*localizer_, std::nullopt, options);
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
  SessionRegistry manager(*localizer_, std::nullopt, SessionOptions());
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
  SessionRegistry manager(*localizer_, std::nullopt, options);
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
  SessionRegistry manager(*localizer_, std::nullopt, SessionOptions());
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
  request.mutable_gps()->mutable_prior()->mutable_geodetic()->set_latitude_deg(10);
  bad.push_back({request, "no geodetic origin"});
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
  SessionRegistry manager(*localizer_, std::nullopt, options);
  v1::OpenSession open = OpenRequest("");
  auto result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_EQ(result.error_code, grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(result.error.find("vehicle_id"), std::string::npos);
  open = OpenRequest("x");
  open.clear_rig();
  result = Open(manager, open, std::make_shared<RecordingSink>());
  EXPECT_NE(result.error.find("open.rig is missing"), std::string::npos) << result.error;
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

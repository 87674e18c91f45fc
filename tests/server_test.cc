// The server over a real loopback connection: the rigloc-server binary is started on a free port,
// driven by the rigloc-client binary and by a raw stub that sends malformed requests.
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <cmath>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>
#include <fcntl.h>
#include <sys/stat.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <future>
#include <sstream>
#include <thread>

#include "core/eval/evaluation.h"
#include "core/geometry/geodetic.h"
#include "core/io/tum.h"
#include "grpc/reflection/v1alpha/reflection.grpc.pb.h"
#include <grpcpp/generic/generic_stub.h>
#include "proto/convert.h"
#include "rigloc/v1/rigloc.grpc.pb.h"
#include "server/credentials.h"
#include "server/session_stream.h"
#include "tests/server_process.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

extern char** environ;

namespace rigloc {
namespace {
namespace fs = std::filesystem;

class ServerTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const auto& small = test::GetSmallWorld();
    const std::string dir = test::MakeTempDir("server");
    const std::string port_file = dir + "/port";
    const std::string binary = test::BinDir() + "/server/rigloc-server";
    std::vector<std::string> args = {binary, "--map", small.map_path, "--listen", "127.0.0.1:0",
                                     "--insecure", "--port-file", port_file, "--log-level", "warn"};
    std::vector<char*> argv;
    for (auto& arg : args) argv.push_back(arg.data());
    argv.push_back(nullptr);
    ASSERT_EQ(posix_spawn(&pid_, binary.c_str(), nullptr, nullptr, argv.data(), environ), 0)
        << "cannot start " << binary;
    for (int i = 0; i < 600 && !fs::exists(port_file); ++i)
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    ASSERT_TRUE(fs::exists(port_file)) << "server did not start";
    std::ifstream(port_file) >> port_;
    address_ = "127.0.0.1:" + std::to_string(port_);
  }
  // A server that did not start fails every test (an assertion in SetUpTestSuite alone would
  // only mark them skipped).
  void SetUp() override { ASSERT_GT(port_, 0) << "the server did not start (see SetUpTestSuite)"; }
  static void TearDownTestSuite() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      int status = 0;
      waitpid(pid_, &status, 0);
      EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "server did not exit cleanly";
    }
  }
  std::unique_ptr<v1::Localization::Stub> Stub() {
    grpc::ChannelArguments arguments;
    arguments.SetMaxSendMessageSize(64 << 20);
    return v1::Localization::NewStub(
        grpc::CreateCustomChannel(address_, grpc::InsecureChannelCredentials(), arguments));
  }
  // A valid request for frame i of the sunny traversal.
  v1::LocalizeRequest GoodRequest(size_t i = 0) {
    const auto& traversal = test::GetSmallWorld().world.queries[0].traversal;
    v1::LocalizeRequest request;
    ToProto(traversal.rig, request.mutable_rig());
    ToProto(traversal.frames[i], request.mutable_frame());
    return request;
  }
  grpc::Status Call(const v1::LocalizeRequest& request, v1::LocalizeResponse* response) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    return Stub()->Localize(&context, request, response);
  }
  void ExpectInvalid(const v1::LocalizeRequest& request, const std::string& fragment) {
    v1::LocalizeResponse response;
    const grpc::Status status = Call(request, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << status.error_message();
    EXPECT_NE(status.error_message().find(fragment), std::string::npos)
        << "'" << status.error_message() << "' lacks '" << fragment << "'";
  }
  void ExpectHealthy() {
    std::string output;
    EXPECT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client health --server " + address_,
                               &output),
              0)
        << output;
    EXPECT_NE(output.find("SERVING"), std::string::npos) << output;
  }

  static pid_t pid_;
  static int port_;
  static std::string address_;
};
pid_t ServerTest::pid_ = -1;
int ServerTest::port_ = 0;
std::string ServerTest::address_;

TEST_F(ServerTest, HealthAndMapInfoThroughTheClient) {
  ExpectHealthy();
  std::string output;
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client map-info --server " + address_,
                             &output),
            0)
      << output;
  EXPECT_NE(output.find("points       " + std::to_string(test::GetSmallWorld().map.num_points())),
            std::string::npos)
      << output;
}

// What grpcurl does first: list the services and fetch a descriptor by reflection.
TEST_F(ServerTest, ReflectionListsServicesLikeGrpcurl) {
  namespace reflection = grpc::reflection::v1alpha;
  auto stub = reflection::ServerReflection::NewStub(
      grpc::CreateChannel(address_, grpc::InsecureChannelCredentials()));
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  auto stream = stub->ServerReflectionInfo(&context);
  reflection::ServerReflectionRequest request;
  request.set_list_services("");
  ASSERT_TRUE(stream->Write(request));
  reflection::ServerReflectionResponse response;
  ASSERT_TRUE(stream->Read(&response));
  std::vector<std::string> services;
  for (const auto& service : response.list_services_response().service())
    services.push_back(service.name());
  EXPECT_NE(std::find(services.begin(), services.end(), "rigloc.v1.Localization"), services.end());
  EXPECT_NE(std::find(services.begin(), services.end(), "grpc.health.v1.Health"), services.end());
  // grpcurl's describe and invoke ask for the file of each listed service; every one must be
  // there (the health service's descriptors come from our own health.proto, linked in).
  std::vector<std::string> symbols = services;
  symbols.push_back("grpc.health.v1.HealthCheckRequest");
  for (const std::string& symbol : symbols) {
    request.set_file_containing_symbol(symbol);
    ASSERT_TRUE(stream->Write(request));
    ASSERT_TRUE(stream->Read(&response));
    ASSERT_TRUE(response.has_file_descriptor_response())
        << symbol << ": " << response.error_response().error_message();
    EXPECT_GE(response.file_descriptor_response().file_descriptor_proto_size(), 1) << symbol;
  }
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(ServerTest, ClientReplaysFramesAndWritesPoses) {
  const auto& small = test::GetSmallWorld();
  const std::string dir = test::MakeTempDir("replay");
  std::string output;
  const std::string command = test::BinDir() + "/client/rigloc-client replay --server " + address_ +
                              " --query " + small.folder + "/queries/sunny --max-frames 6" +
                              " --out-poses " + dir + "/poses.tum --out-stats " + dir +
                              "/stats.csv";
  ASSERT_EQ(test::RunCommand(command, &output), 0) << output;
  const auto poses = ReadTumFile(dir + "/poses.tum");
  const auto stats = ReadFrameStatsCsv(dir + "/stats.csv");
  ASSERT_EQ(stats.size(), 6u);
  EXPECT_GE(poses.size(), 5u);
  const auto summary = Evaluate("replay", small.world.queries[0].ground_truth, poses, stats);
  for (const auto& frame : summary.frames)
    if (frame.has_estimate) {
      EXPECT_LT(frame.position_error_m, 0.25);
    }
}

TEST_F(ServerTest, LocalizeReturnsPoseAndInliers) {
  v1::LocalizeResponse response;
  ASSERT_TRUE(Call(GoodRequest(1), &response).ok());
  ASSERT_EQ(response.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << response.reason();
  EXPECT_GE(response.inliers_size(), 15);
  EXPECT_EQ(static_cast<size_t>(response.inliers_size()), response.stats().num_inliers());
  EXPECT_EQ(response.stats().inliers_per_camera_size(), 4);
  const auto& truth = test::GetSmallWorld().world.queries[0].ground_truth[1].world_from_rig;
  const Rigid3d estimate = FromProto(response.world_from_rig(), "response");
  EXPECT_LT((estimate.translation - truth.translation).norm(), 0.25);
  EXPECT_GT(response.stats().time_total_ms(), 0.0);
  // The checks ran (four cameras: the calibration consistency check) and put nothing off.
  EXPECT_GT(response.stats().time_check_ms(), 0.0);
  EXPECT_LT(response.stats().time_check_ms(), response.stats().time_total_ms());
  EXPECT_EQ(response.stats().ambiguity_deferrals(), 0u);
  // How far to trust it (issue 22): a symmetric 6x6 covariance and 68 % accuracies.
  ASSERT_EQ(response.covariance_size(), 36);
  for (int r = 0; r < 6; ++r) {
    EXPECT_GT(response.covariance(r * 6 + r), 0.0);
    for (int c = 0; c < 6; ++c) {
      EXPECT_TRUE(std::isfinite(response.covariance(r * 6 + c)));
      EXPECT_DOUBLE_EQ(response.covariance(r * 6 + c), response.covariance(c * 6 + r));
    }
  }
  EXPECT_GT(response.accuracy().horizontal_m(), 0.0);
  EXPECT_LT(response.accuracy().horizontal_m(), 1.0);
  EXPECT_GT(response.accuracy().vertical_m(), 0.0);
  EXPECT_GT(response.accuracy().heading_deg(), 0.0);
  EXPECT_LT(response.accuracy().heading_deg(), 5.0);
}

// Exposure timing (issue 22): with a stated delay and the rig's twist, the pose comes back at
// the frame's timestamp, moved back along the twist by the mean delay, its covariance holding
// the delay's spread; the pose the features show comes back beside it. A stated delay without
// a twist, or an implausible one, is refused naming the field.
TEST_F(ServerTest, LocalizeMovesThePoseToTheTimestampWithAStatedExposureDelay) {
  v1::LocalizeResponse plain;
  ASSERT_TRUE(Call(GoodRequest(1), &plain).ok());
  ASSERT_EQ(plain.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << plain.reason();
  EXPECT_FALSE(plain.has_world_from_rig_at_exposure());
  v1::LocalizeRequest request = GoodRequest(1);
  v1::ExposureTiming* exposure = request.mutable_frame()->mutable_exposure();
  exposure->set_delay_mean_s(0.03);
  exposure->set_delay_sigma_s(0.02);
  exposure->mutable_velocity_mps()->set_x(10);
  exposure->mutable_angular_velocity_deg_s()->set_z(0);
  v1::LocalizeResponse timed;
  ASSERT_TRUE(Call(request, &timed).ok());
  ASSERT_EQ(timed.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << timed.reason();
  ASSERT_TRUE(timed.has_world_from_rig_at_exposure());
  const Rigid3d at_exposure = FromProto(timed.world_from_rig_at_exposure(), "at_exposure");
  const Rigid3d at_timestamp = FromProto(timed.world_from_rig(), "world_from_rig");
  EXPECT_NEAR((at_exposure.translation - FromProto(plain.world_from_rig(), "plain").translation).norm(), 0, 1e-9);
  const Eigen::Vector3d back =
      at_exposure.rotation.conjugate() * (at_timestamp.translation - at_exposure.translation);
  EXPECT_NEAR(back.x(), -0.3, 1e-9);
  EXPECT_NEAR(back.tail<2>().norm(), 0, 1e-9);
  // 0.02 s of spread at 10 m/s: 0.2 m along the rig's x, far above the plain pose's accuracy.
  EXPECT_GT(timed.accuracy().horizontal_m(), 0.15);
  EXPECT_LT(plain.accuracy().horizontal_m(), 0.1);
  ASSERT_EQ(timed.covariance_size(), 36);
  EXPECT_NEAR(timed.covariance(3 * 6 + 3), plain.covariance(3 * 6 + 3) + 0.04, 1e-3);

  v1::LocalizeRequest no_twist = GoodRequest(1);
  no_twist.mutable_frame()->mutable_exposure()->set_delay_mean_s(0.03);
  ExpectInvalid(no_twist, "frame.exposure: a stated delay needs the rig's twist");
  v1::LocalizeRequest half_twist = request;
  half_twist.mutable_frame()->mutable_exposure()->clear_angular_velocity_deg_s();
  ExpectInvalid(half_twist, "set both velocity_mps and angular_velocity_deg_s");
  v1::LocalizeRequest long_delay = request;
  long_delay.mutable_frame()->mutable_exposure()->set_delay_mean_s(3);
  ExpectInvalid(long_delay, "frame.exposure.delay_mean_s");
  v1::LocalizeRequest fast = request;
  fast.mutable_frame()->mutable_exposure()->mutable_velocity_mps()->set_x(1e6);
  ExpectInvalid(fast, "frame.exposure.velocity_mps");
  v1::LocalizeRequest nan_sigma = request;
  nan_sigma.mutable_frame()->mutable_exposure()->set_velocity_sigma_mps(std::nan(""));
  ExpectInvalid(nan_sigma, "frame.exposure.velocity_sigma_mps");
}

// The 2D->3D ratio test is the request's to set (issue 21): a looser one keeps more matches in
// exhaustive mode; one outside (0, 1] is refused naming the field, in a call and in a session.
TEST_F(ServerTest, RequestSetsItsOwnRatioTest) {
  size_t matches[2] = {0, 0};
  const double ratios[2] = {0.5, 0.95};
  for (int k = 0; k < 2; ++k) {
    v1::LocalizeRequest request = GoodRequest(1);
    request.mutable_options()->set_mode(v1::LOCALIZATION_MODE_EXHAUSTIVE);
    request.mutable_options()->set_ratio(ratios[k]);
    v1::LocalizeResponse response;
    ASSERT_TRUE(Call(request, &response).ok());
    matches[k] = response.stats().num_matches();
  }
  EXPECT_GT(matches[1], matches[0]) << "ratio 0.5: " << matches[0] << ", 0.95: " << matches[1];
  for (const double bad : {0.0, 1.5, -0.1, std::nan("")}) {
    v1::LocalizeRequest request = GoodRequest(1);
    request.mutable_options()->set_ratio(bad);
    v1::LocalizeResponse response;
    const grpc::Status status = Call(request, &response);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << bad;
    EXPECT_NE(status.error_message().find("options.ratio"), std::string::npos) << status.error_message();
  }
  grpc::ClientContext context;
  auto stream = Stub()->Session(&context);
  v1::SessionRequest open;
  open.mutable_open()->set_vehicle_id("car-ratio");
  ToProto(test::GetSmallWorld().world.queries[0].traversal.rig, open.mutable_open()->mutable_rig());
  open.mutable_open()->mutable_options()->set_ratio(2);
  ASSERT_TRUE(stream->Write(open));
  v1::SessionResponse response;
  EXPECT_FALSE(stream->Read(&response));
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(status.error_message().find("open.options.ratio = 2"), std::string::npos) << status.error_message();
  ExpectHealthy();
}

TEST_F(ServerTest, MalformedRequestsGetInvalidArgumentAndServerStaysUp) {
  v1::LocalizeRequest request = GoodRequest();
  request.clear_rig();
  ExpectInvalid(request, "rig is missing");

  request = GoodRequest();
  request.mutable_frame()->mutable_cameras(2)->mutable_descriptors()->pop_back();
  ExpectInvalid(request, "frame.cameras[2].descriptors");

  request = GoodRequest();
  request.mutable_rig()->mutable_cameras(1)->set_model("KANNALA");
  ExpectInvalid(request, "rig.cameras[1].model");

  request = GoodRequest();
  request.mutable_rig()->mutable_cameras(0)->clear_params();
  ExpectInvalid(request, "rig.cameras[0]: model PINHOLE takes 4 parameters, got 0");

  request = GoodRequest();
  request.mutable_rig()->mutable_cameras(3)->mutable_cam_from_rig()->mutable_rotation()->set_w(7);
  ExpectInvalid(request, "rig.cameras[3].cam_from_rig.rotation has norm");

  request = GoodRequest();  // was accepted, and every frame rejected after a full matching
  request.mutable_rig()->mutable_cameras(2)->mutable_cam_from_rig()->mutable_translation()->set_x(1e300);
  ExpectInvalid(request, "rig.cameras[2].cam_from_rig puts the camera 1e+300 m from the rig's origin (at most 100 m)");

  request = GoodRequest();
  request.mutable_frame()->mutable_cameras(0)->set_camera_index(9);
  ExpectInvalid(request, "camera_index 9 is out of range");

  request = GoodRequest();
  request.mutable_frame()->mutable_cameras(0)->add_keypoints(1.0f);
  ExpectInvalid(request, "must be (x, y) pairs");

  request = GoodRequest();
  request.mutable_frame()->mutable_cameras()->RemoveLast();
  ExpectInvalid(request, "send one entry per camera");

  request = GoodRequest();
  request.mutable_frame()->mutable_cameras(1)->set_keypoints(0, std::nanf(""));
  ExpectInvalid(request, "frame.cameras[1].keypoints[0] is not finite");

  request = GoodRequest();
  request.mutable_options()->set_mode(static_cast<v1::LocalizationMode>(42));
  ExpectInvalid(request, "options.mode 42");

  request = GoodRequest();
  request.mutable_prior()->set_position_uncertainty_m(-5);
  ExpectInvalid(request, "prior.position_uncertainty_m = -5");

  request = GoodRequest();
  request.mutable_prior()->set_heading_deg(std::nan(""));
  ExpectInvalid(request, "prior.heading is not finite");
  v1::LocalizeResponse response;

  request = GoodRequest();
  request.mutable_prior()->mutable_world_from_rig_rotation()->set_w(2);
  ExpectInvalid(request, "prior.world_from_rig_rotation must be a finite unit quaternion (norm 2)");

  request = GoodRequest();
  request.mutable_prior()->set_heading_deg(30);
  request.mutable_prior()->mutable_world_from_rig_rotation()->set_w(1);
  ExpectInvalid(request, "set either heading_deg or world_from_rig_rotation");

  request = GoodRequest();
  request.mutable_prior()->set_heading_deg(1e300);  // was accepted (and localized)
  ExpectInvalid(request, "prior.heading_deg = 1e+300 must be within +-360");

  request = GoodRequest();
  request.mutable_prior()->mutable_geodetic()->set_latitude_deg(95);
  ExpectInvalid(request, "prior.geodetic (95, 0, 0): latitude must be within +-90");

  // Named as the geodetic field the client sent (it was reported as position_in_world).
  request = GoodRequest();
  request.mutable_prior()->mutable_geodetic()->set_altitude_m(1e300);
  ExpectInvalid(request, "altitude within +-10,000 km");

  request = GoodRequest();
  request.mutable_prior()->mutable_geodetic()->set_latitude_deg(1);
  request.mutable_prior()->mutable_position_in_world()->set_x(1);
  ExpectInvalid(request, "set either position_in_world or geodetic");

  // The server is still up and still localizes.
  ExpectHealthy();
  ASSERT_TRUE(Call(GoodRequest(2), &response).ok());
  EXPECT_EQ(response.status(), v1::LOCALIZATION_STATUS_LOCALIZED);
}

// A WGS84 prior (the small world's map has a geodetic origin): converted to the map frame.
TEST_F(ServerTest, GeodeticPriorIsConvertedThroughTheMapOrigin) {
  const auto& small = test::GetSmallWorld();
  const auto& truth = small.world.queries[0].ground_truth[1].world_from_rig;
  const SimOptions sim = test::SmallWorldOptions();
  const Geodetic origin{sim.origin_latitude_deg * M_PI / 180, sim.origin_longitude_deg * M_PI / 180,
                        sim.origin_altitude_m};
  const Geodetic fix = EnuToGeodetic(truth.translation + Eigen::Vector3d(6, -8, 0), origin);
  for (bool right_place : {true, false}) {
    v1::LocalizeRequest request = GoodRequest(1);
    auto* geodetic = request.mutable_prior()->mutable_geodetic();
    // The wrong fix is ~0.01 deg (about 1.1 km) away: outside the map, nothing to match.
    geodetic->set_latitude_deg(fix.latitude * 180 / M_PI + (right_place ? 0 : 0.01));
    geodetic->set_longitude_deg(fix.longitude * 180 / M_PI);
    geodetic->set_altitude_m(fix.altitude);
    request.mutable_prior()->set_heading_deg(YawOf(truth.rotation) * 180 / M_PI);
    request.mutable_prior()->set_position_uncertainty_m(30);
    v1::LocalizeResponse response;
    ASSERT_TRUE(Call(request, &response).ok());
    if (right_place) {
      EXPECT_EQ(response.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << response.reason();
      EXPECT_GT(response.stats().prior_candidates(), 0u);
    } else {
      EXPECT_NE(response.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << response.reason();
      EXPECT_EQ(response.stats().prior_candidates(), 0u);
    }
  }
}

// A rig whose frame is pitched by 90 degrees (its x axis up; the cameras as before): a prior with
// its whole orientation (world_from_rig_rotation) keeps every camera's true matches. A level prior
// at the same heading is 90 degrees off about the side cameras' axis: the front and rear
// cameras' cones point elsewhere (left and right still match).
TEST_F(ServerTest, WholeOrientationPriorFitsARigThatIsNotLevel) {
  const auto& small = test::GetSmallWorld();
  const Rigid3d pitched(Eigen::Quaterniond(Eigen::AngleAxisd(-M_PI / 2, Eigen::Vector3d::UnitY())),
                        Eigen::Vector3d::Zero());
  const Rigid3d truth = small.world.queries[0].ground_truth[1].world_from_rig * pitched;
  RigCalibration rig = small.world.queries[0].traversal.rig;
  for (RigCamera& camera : rig.cameras) camera.cam_from_rig = camera.cam_from_rig * pitched;
  v1::LocalizeResponse responses[2];  // whole orientation, level
  for (int level = 0; level < 2; ++level) {
    v1::LocalizeRequest request = GoodRequest(1);
    request.clear_rig();
    ToProto(rig, request.mutable_rig());
    // Every feature matched (no early acceptance), so each camera's inliers show its cones.
    request.mutable_options()->set_mode(v1::LOCALIZATION_MODE_EXHAUSTIVE);
    auto* prior = request.mutable_prior();
    prior->mutable_position_in_world()->set_x(truth.translation.x() + 3);
    prior->mutable_position_in_world()->set_y(truth.translation.y());
    prior->mutable_position_in_world()->set_z(truth.translation.z());
    prior->set_position_uncertainty_m(10);
    prior->set_heading_uncertainty_deg(3);
    if (level) {
      prior->set_heading_deg(YawOf(truth.rotation) * 180 / M_PI);
    } else {
      const Eigen::Quaterniond& q = truth.rotation;
      prior->mutable_world_from_rig_rotation()->set_w(q.w());
      prior->mutable_world_from_rig_rotation()->set_x(q.x());
      prior->mutable_world_from_rig_rotation()->set_y(q.y());
      prior->mutable_world_from_rig_rotation()->set_z(q.z());
    }
    ASSERT_TRUE(Call(request, &responses[level]).ok());
  }
  const v1::LocalizeResponse& whole = responses[0];
  ASSERT_EQ(whole.status(), v1::LOCALIZATION_STATUS_LOCALIZED) << whole.reason();
  const Rigid3d estimate = FromProto(whole.world_from_rig(), "response");
  EXPECT_LT((estimate.translation - truth.translation).norm(), 0.25);
  EXPECT_LT(RotationAngle(estimate.rotation, truth.rotation), 2 * M_PI / 180);
  const auto& with_whole = whole.stats().inliers_per_camera();
  const auto& with_level = responses[1].stats().inliers_per_camera();
  ASSERT_EQ(with_whole.size(), 4);
  ASSERT_EQ(with_level.size(), 4);
  for (int camera : {0, 2}) {  // front, rear
    EXPECT_GE(with_whole[camera], 20u) << camera;
    EXPECT_LT(with_level[camera], with_whole[camera] / 5) << camera;
  }
}

TEST_F(ServerTest, ConcurrentRequestsWithBadOnesInterleaved) {
  std::vector<std::thread> threads;
  std::atomic<int> localized{0}, invalid{0};
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int k = 0; k < 3; ++k) {
        v1::LocalizeRequest request = GoodRequest((t + k) % 5);
        if (t == 3) request.mutable_frame()->mutable_cameras(0)->set_descriptors("x");
        v1::LocalizeResponse response;
        const grpc::Status status = Call(request, &response);
        if (status.error_code() == grpc::StatusCode::INVALID_ARGUMENT) ++invalid;
        if (status.ok() && response.status() == v1::LOCALIZATION_STATUS_LOCALIZED) ++localized;
      }
    });
  }
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(invalid.load(), 3);
  EXPECT_GE(localized.load(), 8);
}

// Two vehicles stream sessions at once through the client binary; each gets its own fused
// trajectory with bounded error; then one reconnects and resumes.
TEST_F(ServerTest, TwoVehicleSessionsAtOnceAndResume) {
  const auto& small = test::GetSmallWorld();
  const std::string dir = test::MakeTempDir("sessions");
  const std::vector<std::pair<std::string, std::string>> vehicles = {{"car-a", "sunny"},
                                                                     {"car-b", "overcast"}};
  std::vector<std::string> outputs(vehicles.size());
  std::vector<int> codes(vehicles.size());
  std::vector<std::thread> threads;
  for (size_t v = 0; v < vehicles.size(); ++v)
    threads.emplace_back([&, v] {
      codes[v] = test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " +
                                      address_ + " --vehicle " + vehicles[v].first + " --query " +
                                      small.folder + "/queries/" + vehicles[v].second +
                                      " --speed " + std::to_string(20 / test::Slowdown()) +
                                      " --out-dir " + dir + "/" + vehicles[v].first,
                                  &outputs[v]);
    });
  for (auto& thread : threads) thread.join();
  for (size_t v = 0; v < vehicles.size(); ++v) {
    ASSERT_EQ(codes[v], 0) << outputs[v];
    EXPECT_NE(outputs[v].find("closed by the client"), std::string::npos) << outputs[v];
    const auto fused = ReadTumFile(dir + "/" + vehicles[v].first + "/fused.tum");
    const auto truth = ReadTumFile(small.folder + "/queries/" + vehicles[v].second + "/groundtruth_vio.txt");
    ASSERT_GT(fused.size(), truth.size() / 2) << outputs[v];
    // Error of every fused pose against the truth at its timestamp (both at VIO timestamps).
    size_t matched = 0;
    double max_error = 0;
    for (const auto& pose : fused) {
      auto it = std::lower_bound(truth.begin(), truth.end(), pose.timestamp - 1e-6,
                                 [](const StampedPose& p, double t) { return p.timestamp < t; });
      if (it == truth.end() || std::abs(it->timestamp - pose.timestamp) > 1e-3) continue;
      ++matched;
      max_error = std::max(max_error, (it->world_from_rig.translation - pose.world_from_rig.translation)
                                          .head<2>()
                                          .norm());
    }
    EXPECT_EQ(matched, fused.size());
    EXPECT_LT(max_error, 0.5) << vehicles[v].first;
  }
  // Detach after 5 frames, then resume: the server keeps the fusion state.
  std::string output;
  const std::string base = test::BinDir() + "/client/rigloc-client session --server " + address_ +
                           " --vehicle car-c --speed 0 --linger 1 --query " + small.folder +
                           "/queries/sunny --out-dir " + dir + "/car-c";
  ASSERT_EQ(test::RunCommand(base + " --detach-after-frames 5", &output), 0) << output;
  EXPECT_NE(output.find("(new)"), std::string::npos) << output;
  ASSERT_EQ(test::RunCommand(base + " --resume --max-frames 8", &output), 0) << output;
  EXPECT_NE(output.find("(resumed)"), std::string::npos) << output;
  // Resuming a vehicle the server does not know: a new session needs the rig.
  EXPECT_NE(test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + address_ +
                                 " --vehicle car-unknown --resume --query " + small.folder +
                                 "/queries/sunny --out-dir " + dir + "/car-unknown",
                             &output),
            0);
  EXPECT_NE(output.find("open.rig is missing"), std::string::npos) << output;
  ExpectHealthy();
}

// GetServerStats counts unary calls (valid, invalid, localized) and sessions (opened, closed,
// their frames), as deltas between two calls; the client prints them as JSON.
TEST_F(ServerTest, ServerStatsCountRequestsAndSessions) {
  auto stats = [&] {
    grpc::ClientContext context;
    v1::ServerStats out;
    EXPECT_TRUE(Stub()->GetServerStats(&context, v1::GetServerStatsRequest(), &out).ok());
    return out;
  };
  const v1::ServerStats before = stats();
  v1::LocalizeResponse response;
  ASSERT_TRUE(Call(GoodRequest(0), &response).ok());
  v1::LocalizeRequest bad = GoodRequest(0);
  bad.clear_rig();
  EXPECT_FALSE(Call(bad, &response).ok());
  const auto& small = test::GetSmallWorld();
  std::string output;
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + address_ +
                                 " --vehicle stats-car --speed 0 --linger 1 --max-frames 3 --query " +
                                 small.folder + "/queries/sunny --out-dir " + test::MakeTempDir("stats"),
                             &output),
            0)
      << output;
  const v1::ServerStats after = stats();
  EXPECT_EQ(after.localize_requests() - before.localize_requests(), 2u);
  EXPECT_EQ(after.localize_invalid() - before.localize_invalid(), 1u);
  EXPECT_EQ(after.localize_localized() - before.localize_localized(), 1u);
  EXPECT_GT(after.localize_ms_median(), 0);
  EXPECT_EQ(after.sessions_opened() - before.sessions_opened(), 1u);
  EXPECT_EQ(after.sessions_closed() - before.sessions_closed(), 1u);
  EXPECT_EQ(after.session_totals().frames_received() - before.session_totals().frames_received(), 3u);
  EXPECT_GT(after.session_totals().vio_motions(), before.session_totals().vio_motions());
  EXPECT_GT(after.uptime_s(), before.uptime_s());
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client stats --server " + address_, &output), 0)
      << output;
  EXPECT_NE(output.find("\"sessions_closed\""), std::string::npos) << output;
  EXPECT_NE(output.find("\"frames_received\""), std::string::npos) << output;
}

// A server that accepts the connection but never answers (a bare TCP listener): the session
// replay ends at its deadline (replay time + linger + --timeout) with an error, and the load
// test reports the failed sessions, instead of either hanging.
TEST_F(ServerTest, SessionAgainstASilentServerEndsAtItsDeadline) {
  const int listener = socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(listener, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(bind(listener, reinterpret_cast<sockaddr*>(&address), sizeof(address)), 0);
  ASSERT_EQ(listen(listener, 16), 0);
  socklen_t length = sizeof(address);
  ASSERT_EQ(getsockname(listener, reinterpret_cast<sockaddr*>(&address), &length), 0);
  const std::string silent = "127.0.0.1:" + std::to_string(ntohs(address.sin_port));
  const auto& small = test::GetSmallWorld();
  std::string output;
  const auto start = std::chrono::steady_clock::now();
  EXPECT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + silent +
                                 " --timeout 1 --speed 0 --linger 0 --max-frames 1 --query " +
                                 small.folder + "/queries/sunny --out-dir " + test::MakeTempDir("silent"),
                             &output),
            2)
      << output;
  EXPECT_NE(output.find("Session failed"), std::string::npos) << output;
  EXPECT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client load --server " + silent +
                                 " --timeout 1 --speed 20 --linger 0 --max-frames 1 --vehicles 2 --query " +
                                 small.folder + "/queries/sunny",
                             &output),
            1)
      << output;
  EXPECT_NE(output.find("failed session: 2 vehicles:"), std::string::npos) << output;
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(), 30);
  close(listener);
}

// The load test drives several vehicles' sessions at once, each over its own connection, and
// prints one row per vehicle count; a server that refuses sessions makes it fail, naming why.
TEST_F(ServerTest, LoadTestRunsVehiclesAtOnce) {
  const auto& small = test::GetSmallWorld();
  std::string output;
  const std::string plot = test::MakeTempDir("load") + "/load";
  const std::string command = test::BinDir() + "/client/rigloc-client load --server " + address_ +
                              " --query " + small.folder + "/queries/sunny --vehicles 1,3" +
                              " --max-frames 3 --speed 5 --linger 1 --plot " + plot;
  ASSERT_EQ(test::RunCommand(command, &output), 0) << output;
  EXPECT_GT(fs::file_size(plot + ".png"), 1000u) << output;
  EXPECT_GT(fs::file_size(plot + ".svg"), 1000u) << output;
  // Rows: vehicles, failed, | frames, results, dropped, loc% | ... | ... fused% | ATE.
  for (const std::string count : {"1", "3"}) {
    std::istringstream lines(output);
    std::string line;
    bool found = false;
    while (std::getline(lines, line)) {
      std::istringstream fields(line);
      std::string vehicles, failed, bar, frames, results;
      if (!(fields >> vehicles >> failed >> bar >> frames >> results) || vehicles != count || bar != "|")
        continue;
      found = true;
      EXPECT_EQ(failed, "0") << line;
      EXPECT_EQ(std::stoul(frames), 3 * std::stoul(count)) << line;
      EXPECT_GE(std::stoul(results), 1u) << line;
    }
    EXPECT_TRUE(found) << "no row for " << count << " vehicles:\n" << output;
  }
  EXPECT_EQ(output.find("failed session"), std::string::npos) << output;
  // Nobody listens on port 1: every session fails, and the run says so with exit code 1.
  EXPECT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client load --server 127.0.0.1:1 --query " +
                                 small.folder + "/queries/sunny --vehicles 2 --max-frames 1 --linger 0",
                             &output),
            1)
      << output;
  EXPECT_NE(output.find("failed session: 2 vehicles:"), std::string::npos) << output;
  ExpectHealthy();
}

// Protocol errors end the stream with a status; bad messages inside a session are answered with
// SessionError while the session, and the server, go on.
TEST_F(ServerTest, SessionStreamErrors) {
  const auto& traversal = test::GetSmallWorld().world.queries[0].traversal;
  {
    grpc::ClientContext context;
    auto stream = Stub()->Session(&context);
    v1::SessionRequest request;
    ToProto(traversal.vio[0], request.mutable_vio());
    ASSERT_TRUE(stream->Write(request));
    stream->WritesDone();
    v1::SessionResponse response;
    EXPECT_FALSE(stream->Read(&response));
    const grpc::Status status = stream->Finish();
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
    EXPECT_NE(status.error_message().find("first request"), std::string::npos);
  }
  grpc::ClientContext context;
  auto stream = Stub()->Session(&context);
  v1::SessionRequest request;
  request.mutable_open()->set_vehicle_id("car-errors");
  ToProto(traversal.rig, request.mutable_open()->mutable_rig());
  ASSERT_TRUE(stream->Write(request));
  v1::SessionResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_opened());
  request.Clear();
  ToProto(traversal.frames[0], request.mutable_frame());
  request.mutable_frame()->mutable_cameras(1)->set_descriptors("short");
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_error());
  EXPECT_NE(response.error().message().find("frame.cameras[1]"), std::string::npos)
      << response.error().message();
  request.Clear();
  ToProto(traversal.vio[0], request.mutable_vio());
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  EXPECT_TRUE(response.has_fused());
  // A GPS fix with its sigmas: the pose before tracking states them (issue 22); a bad sigma is
  // named.
  request.Clear();
  request.mutable_gps()->set_timestamp(traversal.vio[0].timestamp_curr);
  ToProto(traversal.gps[0], request.mutable_gps()->mutable_prior());
  request.mutable_gps()->set_sigma_position_m(3);
  request.mutable_gps()->set_sigma_heading_deg(2);
  ASSERT_TRUE(stream->Write(request));
  request.Clear();
  ToProto(traversal.vio[1], request.mutable_vio());
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_fused());
  EXPECT_EQ(response.fused().source(), v1::POSE_SOURCE_GPS);
  ASSERT_EQ(response.fused().covariance_size(), 36);
  EXPECT_NEAR(response.fused().accuracy().horizontal_m(), 1.5096 * 3, 0.05);
  EXPECT_NEAR(response.fused().accuracy().heading_deg(), 0.9945 * 2, 0.05);
  request.Clear();
  request.mutable_gps()->set_timestamp(traversal.vio[1].timestamp_curr);
  ToProto(traversal.gps[0], request.mutable_gps()->mutable_prior());
  request.mutable_gps()->set_sigma_position_m(-1);
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_error());
  EXPECT_NE(response.error().message().find("gps.sigma_position_m = -1"), std::string::npos)
      << response.error().message();
  request.Clear();
  request.mutable_close();
  ASSERT_TRUE(stream->Write(request));
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_closed());
  EXPECT_EQ(response.closed().stats().errors(), 2u);
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
  ExpectHealthy();
}

// The README's grpcurl session example, sent as grpcurl would send it (JSON -> protobuf).
TEST_F(ServerTest, ReadmeSessionExampleWorks) {
  std::ifstream readme(std::string(RIGLOC_SOURCE_DIR) + "/README.md");
  ASSERT_TRUE(readme.good());
  std::vector<std::string> lines;
  std::string line;
  bool inside = false;
  while (std::getline(readme, line)) {
    if (line.find("rigloc.v1.Localization/Session <<'EOF'") != std::string::npos) {
      inside = true;
      continue;
    }
    if (inside && line == "EOF") break;
    if (inside) lines.push_back(line);
  }
  ASSERT_EQ(lines.size(), 3u) << "the README's session example was not found";
  grpc::ClientContext context;
  auto stream = Stub()->Session(&context);
  for (const std::string& json : lines) {
    v1::SessionRequest request;
    ASSERT_TRUE(google::protobuf::util::JsonStringToMessage(json, &request).ok()) << json;
    ASSERT_TRUE(stream->Write(request));
  }
  stream->WritesDone();
  std::vector<v1::SessionResponse::MessageCase> kinds;
  v1::SessionResponse response;
  while (stream->Read(&response)) kinds.push_back(response.message_case());
  EXPECT_TRUE(stream->Finish().ok());
  ASSERT_EQ(kinds.size(), 3u);
  EXPECT_EQ(kinds[0], v1::SessionResponse::kOpened);
  EXPECT_EQ(kinds[1], v1::SessionResponse::kFused);
  EXPECT_EQ(kinds[2], v1::SessionResponse::kClosed);
}

// Bytes that are no protobuf are answered INVALID_ARGUMENT with a message naming the message
// type, in unary calls and in a session (there after a SessionError); gRPC alone answered
// INTERNAL with no message, and ended the session with OK.
TEST_F(ServerTest, MalformedProtobufIsInvalidArgument) {
  auto channel = grpc::CreateChannel(address_, grpc::InsecureChannelCredentials());
  grpc::GenericStub stub(channel);
  const std::string garbage("\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x0a\x09", 12);
  grpc::Slice slice(garbage);
  const grpc::ByteBuffer request(&slice, 1);
  for (const std::string method : {"Localize", "GetMapInfo", "GetServerStats"}) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    grpc::ByteBuffer response;
    std::promise<grpc::Status> done;
    stub.UnaryCall(&context, "/rigloc.v1.Localization/" + method, grpc::StubOptions(), &request,
                   &response, [&](grpc::Status status) { done.set_value(status); });
    const grpc::Status status = done.get_future().get();
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << method;
    EXPECT_NE(status.error_message().find("is not a valid rigloc.v1."), std::string::npos)
        << method << ": " << status.error_message();
  }
  // A session: open, then garbage.
  grpc::CompletionQueue cq;
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  auto call = stub.PrepareCall(&context, "/rigloc.v1.Localization/Session", &cq);
  void* tag = nullptr;
  bool ok = false;
  auto step = [&](int expected_tag) {
    EXPECT_TRUE(cq.Next(&tag, &ok));
    EXPECT_EQ(tag, reinterpret_cast<void*>(static_cast<intptr_t>(expected_tag)));
    return ok;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  ASSERT_TRUE(step(1));
  v1::SessionRequest open;
  open.mutable_open()->set_vehicle_id("car-garbage");
  ToProto(test::GetSmallWorld().world.queries[0].traversal.rig, open.mutable_open()->mutable_rig());
  grpc::ByteBuffer open_bytes;
  bool own = false;
  ASSERT_TRUE(grpc::SerializationTraits<v1::SessionRequest>::Serialize(open, &open_bytes, &own).ok());
  call->Write(open_bytes, reinterpret_cast<void*>(2));
  ASSERT_TRUE(step(2));
  call->Write(request, reinterpret_cast<void*>(3));
  ASSERT_TRUE(step(3));
  std::vector<v1::SessionResponse> responses;
  for (int k = 0; k < 5; ++k) {
    grpc::ByteBuffer bytes;
    call->Read(&bytes, reinterpret_cast<void*>(4));
    if (!step(4)) break;
    v1::SessionResponse response;
    ASSERT_TRUE(grpc::SerializationTraits<v1::SessionResponse>::Deserialize(&bytes, &response).ok());
    responses.push_back(response);
  }
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(5));
  step(5);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << status.error_message();
  EXPECT_NE(status.error_message().find("request 2 of the stream is not a valid rigloc.v1.SessionRequest"),
            std::string::npos) << status.error_message();
  ASSERT_EQ(responses.size(), 2u);
  EXPECT_TRUE(responses[0].has_opened());
  EXPECT_TRUE(responses[1].has_error());
  cq.Shutdown();
  while (cq.Next(&tag, &ok)) {
  }
  ExpectHealthy();
}

// A stub whose channel reads ahead only 1 KB per stream (no BDP growth): a client that does not
// read stalls the server's writes after a few responses.
std::unique_ptr<v1::Localization::Stub> SmallWindowStub(const std::string& address) {
  grpc::ChannelArguments arguments;
  arguments.SetInt(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, 1024);
  arguments.SetInt(GRPC_ARG_HTTP2_BDP_PROBE, 0);
  return v1::Localization::NewStub(
      grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), arguments));
}

// Opens `vehicle`'s session on `stream` (unless !open: it is open) and sends `motions` VIO
// motions (a fused pose each);
// false as soon as a write fails.
template <typename Stream>
bool OpenAndSendVio(Stream* stream, const std::string& vehicle, size_t motions, bool open = true) {
  const auto& traversal = test::GetSmallWorld().world.queries[0].traversal;
  v1::SessionRequest request;
  request.mutable_open()->set_vehicle_id(vehicle);
  ToProto(traversal.rig, request.mutable_open()->mutable_rig());
  if (open && !stream->Write(request)) return false;
  for (size_t k = 0; k < motions; ++k) {
    request.Clear();
    VioMotion motion = traversal.vio[k % traversal.vio.size()];
    motion.timestamp_prev = k * 0.01;
    motion.timestamp_curr = (k + 1) * 0.01;
    ToProto(motion, request.mutable_vio());
    if (!stream->Write(request)) return false;
  }
  return true;
}

// A client with a 1 KiB receive window that sends thousands of VIO motions without reading, then
// cancels: the write in flight fails after the read side ended. The server used to skip Finish
// there, and SIGTERM then waited forever; now it exits 0 within its drain timeout (gRPC's
// graceful shutdown waits for the unread bytes of that connection until the deadline).
TEST_F(ServerTest, StuckClientDoesNotHangShutdown) {
  OwnServer server = StartOwnServer({"--drain-timeout", "3", "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  auto stub = SmallWindowStub(server.address);
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  for (int vehicle = 0; vehicle < 3; ++vehicle) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    auto stream = stub->Session(contexts.back().get());
    OpenAndSendVio(stream.get(), "stuck-" + std::to_string(vehicle), 3000);
    if (vehicle == 0) stream->WritesDone();  // one half-closes first, as in the report
    contexts.back()->TryCancel();
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  kill(server.pid, SIGTERM);
  double seconds = 0;
  EXPECT_EQ(WaitForExit(server.pid, 15, &seconds), 0) << ReadAll(server.log);
  EXPECT_LT(seconds, 3 + 2.0) << ReadAll(server.log);
}

// Connections without a call in flight do not hold a shutdown: gRPC's Shutdown waits for every
// connection to close, so a raw TCP connection that never sent a byte, or a client's idle
// channel, held the server for its whole --drain-timeout. Calls still in flight at the SIGTERM
// are answered first (Localize calls queued on one worker).
TEST_F(ServerTest, ConnectionsWithoutCallsDoNotHoldShutdown) {
  const double drain_timeout = 20;
  OwnServer server = StartOwnServer(
      {"--drain-timeout", std::to_string(drain_timeout), "--threads", "1", "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  const int raw = test::ConnectLoopback(server.port);  // never sends a byte
  ASSERT_GE(raw, 0);
  grpc::ChannelArguments arguments;
  arguments.SetMaxSendMessageSize(64 << 20);
  auto stub = v1::Localization::NewStub(
      grpc::CreateCustomChannel(server.address, grpc::InsecureChannelCredentials(), arguments));
  {
    grpc::ClientContext context;
    v1::MapInfo info;
    ASSERT_TRUE(stub->GetMapInfo(&context, v1::GetMapInfoRequest(), &info).ok());
  }
  // Exhaustive matching, queued behind each other on the one worker.
  const int calls = 6;
  std::vector<std::future<grpc::Status>> answers;
  for (int i = 0; i < calls; ++i)
    answers.push_back(std::async(std::launch::async, [&, i] {
      v1::LocalizeRequest request = GoodRequest(static_cast<size_t>(i));
      request.mutable_options()->set_mode(v1::LOCALIZATION_MODE_EXHAUSTIVE);
      grpc::ClientContext context;
      context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
      v1::LocalizeResponse response;
      return stub->Localize(&context, request, &response);
    }));
  uint32_t inflight = 0;
  for (int poll = 0; poll < 400 && inflight < 2; ++poll) {
    grpc::ClientContext context;
    v1::ServerStats stats;
    if (stub->GetServerStats(&context, v1::GetServerStatsRequest(), &stats).ok()) inflight = stats.localize_inflight();
    if (inflight < 2) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ASSERT_GE(inflight, 2u) << "the Localize calls were not in flight together";
  kill(server.pid, SIGTERM);
  double seconds = 0;
  EXPECT_EQ(WaitForExit(server.pid, drain_timeout + 10, &seconds), 0) << ReadAll(server.log);
  std::printf("shutdown with a raw and an idle connection and %u calls in flight: %.2f s\n", inflight, seconds);
  EXPECT_LT(seconds, drain_timeout / 2) << ReadAll(server.log);
  size_t answered = 0;
  for (auto& answer : answers) {
    const grpc::Status status = answer.get();
    // Answered, or (not yet received when the shutdown began) refused as unavailable; never cut.
    EXPECT_TRUE(status.ok() || status.error_code() == grpc::StatusCode::UNAVAILABLE)
        << status.error_code() << ": " << status.error_message();
    answered += status.ok();
  }
  EXPECT_GE(answered, inflight);  // every call in flight at the SIGTERM was answered
  close(raw);
}

// A client that stops reading while its session is open and goes on sending (behind a proxy
// that stopped forwarding the server's bytes: its socket buffers fill, not only its HTTP/2
// window): SIGTERM still ends the server within its drain timeout and a second. An outside
// Python client in this setup held gRPC's Shutdown for 13-16 s whatever --drain-timeout said
// (now 4.0 s with --drain-timeout 3: the drain's hard stop in server/main.cc); this C++ client
// has not reproduced that hold (2.1 s without the hard stop), so the test guards the bound.
// A TCP proxy on loopback to `target_port` whose server-to-client direction stops while
// `paused` (a client, or a network, that stopped taking the server's bytes: the server's socket
// buffer fills, not only its HTTP/2 window).
class PausableProxy {
 public:
  explicit PausableProxy(int target_port) : target_port_(target_port) {
    listener_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    bind(listener_, reinterpret_cast<sockaddr*>(&address), sizeof(address));
    listen(listener_, 4);
    socklen_t length = sizeof(address);
    getsockname(listener_, reinterpret_cast<sockaddr*>(&address), &length);
    port_ = ntohs(address.sin_port);
    accepter_ = std::thread([this] {
      const int client = accept(listener_, nullptr, nullptr);
      if (client < 0) return;
      const int server = test::ConnectLoopback(target_port_);
      fds_ = {client, server};
      const int small = 65536;
      for (const int fd : fds_) setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &small, sizeof(small));
      pumps_.emplace_back([this, client, server] { Pump(client, server, false); });
      pumps_.emplace_back([this, client, server] { Pump(server, client, true); });
    });
  }
  ~PausableProxy() {
    stop_ = true;
    shutdown(listener_, SHUT_RDWR);
    close(listener_);
    accepter_.join();
    for (const int fd : fds_) shutdown(fd, SHUT_RDWR);
    for (std::thread& pump : pumps_) pump.join();
    for (const int fd : fds_) close(fd);
  }
  int port() const { return port_; }
  std::atomic<bool> paused{false};

 private:
  void Pump(int from, int to, bool pausable) {
    char buffer[65536];
    while (!stop_) {
      if (pausable && paused) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        continue;
      }
      const ssize_t n = recv(from, buffer, sizeof(buffer), 0);
      if (n <= 0 || send(to, buffer, static_cast<size_t>(n), MSG_NOSIGNAL) != n) break;
    }
  }
  const int target_port_;
  int listener_ = -1, port_ = 0;
  std::vector<int> fds_;
  std::atomic<bool> stop_{false};
  std::thread accepter_;
  std::vector<std::thread> pumps_;
};

TEST_F(ServerTest, AClientThatStoppedReadingDoesNotHoldShutdownPastTheDrainTimeout) {
  const double drain_timeout = 2;
  OwnServer server = StartOwnServer({"--drain-timeout", std::to_string(drain_timeout), "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  PausableProxy proxy(server.port);
  auto stub = v1::Localization::NewStub(grpc::CreateChannel("127.0.0.1:" + std::to_string(proxy.port()),
                                                            grpc::InsecureChannelCredentials()));
  grpc::ClientContext context;
  auto stream = stub->Session(&context);
  ASSERT_TRUE(OpenAndSendVio(stream.get(), "stopped-reading", 0));
  v1::SessionResponse response;
  ASSERT_TRUE(stream->Read(&response));  // opened
  proxy.paused = true;
  // The client goes on writing (it stopped reading, not sending) through the SIGTERM.
  std::thread writer([&] { OpenAndSendVio(stream.get(), "stopped-reading", 100000, /*open=*/false); });
  std::this_thread::sleep_for(std::chrono::milliseconds(1500));
  kill(server.pid, SIGTERM);
  double seconds = 0;
  EXPECT_EQ(WaitForExit(server.pid, 60, &seconds), 0) << ReadAll(server.log);
  std::printf("shutdown with a session whose client stopped reading: %.2f s (--drain-timeout %.0f)\n", seconds,
              drain_timeout);
  EXPECT_LT(seconds, drain_timeout + 2.0) << ReadAll(server.log);
  context.TryCancel();
  writer.join();
}

// A client that stops reading its responses and closes its session: the server's writes stall
// on flow control with the finish due; after kStalledWriteSeconds the call is cancelled rather
// than held until the connection closes (before, the client found every response waiting and
// an OK status whenever it came back).
TEST_F(ServerTest, AClientThatStopsReadingIsCancelledAfterItsSessionEnds) {
  OwnServer server = StartOwnServer({"--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  auto stub = SmallWindowStub(server.address);
  grpc::ClientContext context;
  auto stream = stub->Session(&context);
  ASSERT_TRUE(OpenAndSendVio(stream.get(), "not-reading", 3000));  // far more than the window
  v1::SessionRequest request;
  request.Clear();
  request.mutable_close();
  ASSERT_TRUE(stream->Write(request));
  stream->WritesDone();
  std::this_thread::sleep_for(std::chrono::duration<double>(kStalledWriteSeconds + 2));
  v1::SessionResponse response;
  size_t read = 0, closed = 0;
  while (stream->Read(&response)) {
    ++read;
    closed += response.has_closed();
  }
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::CANCELLED) << status.error_message() << "; read " << read;
  EXPECT_EQ(closed, 0u) << read;  // the SessionClosed was still queued behind the stalled write
  EXPECT_LT(read, 3000u);
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 15), 0) << ReadAll(server.log);
}

// SIGTERM drains: the open session is closed with DRAINING (reconnect), the server exits 0, and
// rigloc-client session reconnects to the server that replaces it on the same port and finishes
// the replay there.
TEST_F(ServerTest, SigtermDrainsAndTheClientReconnects) {
  OwnServer first = StartOwnServer({"--drain-timeout", "5"});
  ASSERT_GT(first.port, 0);
  const auto& small = test::GetSmallWorld();
  const std::string out = test::MakeTempDir("reconnect");
  const std::string client_log = out + "/client.log";
  const std::string command = test::BinDir() + "/client/rigloc-client session --server " +
                              first.address + " --query " + small.folder +
                              "/queries/sunny --vehicle car-drain --speed 1 --max-frames 12 --out-dir " +
                              out + " > " + client_log + " 2>&1";
  pid_t client = -1;
  const char* argv[] = {"/bin/sh", "-c", command.c_str(), nullptr};
  ASSERT_EQ(posix_spawn(&client, "/bin/sh", nullptr, nullptr, const_cast<char**>(argv), environ), 0);
  // SIGTERM once the session is open (under ThreadSanitizer the client can take seconds).
  const auto open_deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (ReadAll(first.log).find("session 'car-drain' opened") == std::string::npos &&
         std::chrono::steady_clock::now() < open_deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  kill(first.pid, SIGTERM);
  double seconds = 0;
  EXPECT_EQ(WaitForExit(first.pid, 15, &seconds), 0) << ReadAll(first.log);
  EXPECT_LT(seconds, 5.0 + 1.0);
  const std::string log = ReadAll(first.log);
  EXPECT_NE(log.find("draining 1 sessions"), std::string::npos) << log;
  OwnServer second = StartOwnServer({}, first.address);
  EXPECT_EQ(WaitForExit(client, 120), 0) << ReadAll(client_log);
  const std::string client_output = ReadAll(client_log);
  EXPECT_NE(client_output.find("draining"), std::string::npos) << client_output;
  EXPECT_NE(client_output.find(", 1 reconnects"), std::string::npos) << client_output;
  kill(second.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(second.pid, 15), 0) << ReadAll(second.log);
}

// A SIGTERM while the map loads is not lost (the handlers used to be installed after the load;
// as a container's PID 1 the server then served until killed): the server exits 0 right after
// the load without serving. The map comes through a FIFO, so the load lasts until the test
// writes it.
TEST_F(ServerTest, SigtermDuringTheMapLoadIsNotLost) {
  const std::string dir = test::MakeTempDir("fifo-map");
  const std::string fifo = dir + "/map.rlm";
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  OwnServer server = StartOwnServer({}, "127.0.0.1:0", fifo, /*wait_for_port=*/false);
  // Opens once the server opened it to read (polled: a server that never reads fails the test
  // instead of hanging it).
  int fd = -1;
  for (int i = 0; i < 600 && fd < 0; ++i) {
    fd = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    if (fd < 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_GE(fd, 0) << ReadAll(server.log);
  fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) & ~O_NONBLOCK);
  kill(server.pid, SIGTERM);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  const std::string bytes = ReadAll(test::GetSmallWorld().map_path);
  size_t written = 0;
  while (written < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + written, bytes.size() - written);
    if (n <= 0) break;
    written += static_cast<size_t>(n);
  }
  ::close(fd);
  EXPECT_EQ(WaitForExit(server.pid, 60), 0) << ReadAll(server.log);
  const std::string log = ReadAll(server.log);
  EXPECT_NE(log.find("exiting without serving"), std::string::npos) << log;
  EXPECT_EQ(log.find("listening on"), std::string::npos) << log;
}

// Certificates made with Debian's openssl for the TLS tests (never committed): a CA, a server
// certificate for 127.0.0.1 and localhost, a client certificate (common name car-1) and an
// unrelated CA.
struct TestPki {
  std::string dir, ca, server_cert, server_key, client_cert, client_key, other_ca;
};
const TestPki& GetPki() {
  static const TestPki pki = [] {
    TestPki p;
    p.dir = test::MakeTempDir("pki");
    const std::string key = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
    const std::string script =
        "cd " + p.dir + " && set -e && "
        "openssl req -x509 " + key + " -keyout ca.key -out ca.pem -days 2 -subj /CN=rigloc-test-ca && "
        "openssl req " + key + " -keyout server.key -out server.csr -subj /CN=localhost && "
        "printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\\n' > server.ext && "
        "openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem "
        "-days 2 -extfile server.ext && "
        "openssl req " + key + " -keyout client.key -out client.csr -subj /CN=car-1 && "
        "openssl x509 -req -in client.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out client.pem -days 2 && "
        "openssl req -x509 " + key + " -keyout other.key -out other.pem -days 2 -subj /CN=other-ca";
    std::string output;
    EXPECT_EQ(test::RunCommand(script, &output), 0) << output;
    p.ca = p.dir + "/ca.pem";
    p.server_cert = p.dir + "/server.pem";
    p.server_key = p.dir + "/server.key";
    p.client_cert = p.dir + "/client.pem";
    p.client_key = p.dir + "/client.key";
    p.other_ca = p.dir + "/other.pem";
    return p;
  }();
  return pki;
}

// What `rigloc token new` does (tests/cli_test.cc runs the tool itself): appends a credential
// to `tokens` and writes its token to `token_file`.
void NewToken(const std::string& tokens, const std::string& vehicles, const std::string& role,
              const std::string& token_file) {
  const std::string token = rigloc::NewToken();
  std::vector<std::string> ids;
  std::stringstream list(vehicles);
  for (std::string id; std::getline(list, id, ',');) ids.push_back(id);
  AppendCredentialLine(tokens, CredentialLine(token, RoleFromName(role, "role"), ids, ""));
  std::ofstream(token_file) << token << "\n";
}

// TLS with per-vehicle tokens: plaintext and a wrong CA cannot connect; no token or an unknown
// one is UNAUTHENTICATED; a vehicle's token opens its own session only and no operator RPC; an
// operator's token reads the stats; a token added with `rigloc token new` works after SIGHUP,
// without a restart.
TEST_F(ServerTest, TlsAndPerVehicleTokens) {
  const TestPki& pki = GetPki();
  const std::string dir = test::MakeTempDir("tokens");
  const std::string tokens = dir + "/tokens";
  NewToken(tokens, "car-1", "vehicle", dir + "/car-1.token");
  NewToken(tokens, "*", "operator", dir + "/operator.token");
  EXPECT_EQ(fs::status(tokens).permissions() & fs::perms::others_read, fs::perms::none);
  EXPECT_EQ(ReadAll(tokens).find(ReadAll(dir + "/car-1.token").substr(0, 20)), std::string::npos)
      << "the tokens file must hold hashes only";
  OwnServer server = StartOwnServer({"--tls-cert", pki.server_cert, "--tls-key", pki.server_key,
                                     "--tokens", tokens, "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  const std::string client = test::BinDir() + "/client/rigloc-client ";
  const std::string at = " --server " + server.address + " --timeout 5";
  const std::string tls = at + " --tls-ca " + pki.ca;
  std::string output;
  // Transport.
  EXPECT_NE(test::RunCommand(client + "health" + at, &output), 0) << output;  // plaintext
  EXPECT_NE(test::RunCommand(client + "health" + at + " --tls-ca " + pki.other_ca, &output), 0) << output;
  EXPECT_EQ(test::RunCommand(client + "health" + tls, &output), 0) << output;  // health needs no token
  // Authentication.
  EXPECT_NE(test::RunCommand(client + "map-info" + tls, &output), 0);
  EXPECT_NE(output.find("no token"), std::string::npos) << output;
  EXPECT_NE(output.find("gRPC code 16"), std::string::npos) << output;  // UNAUTHENTICATED
  std::ofstream(dir + "/forged.token") << "rlt_0123456789\n";
  EXPECT_NE(test::RunCommand(client + "map-info" + tls + " --token-file " + dir + "/forged.token", &output), 0);
  EXPECT_NE(output.find("unknown token"), std::string::npos) << output;
  // Authorization.
  const std::string vehicle = tls + " --token-file " + dir + "/car-1.token";
  EXPECT_EQ(test::RunCommand(client + "map-info" + vehicle, &output), 0) << output;
  EXPECT_EQ(output.find(test::GetSmallWorld().folder), std::string::npos) << "server paths leak: " << output;
  EXPECT_NE(test::RunCommand(client + "stats" + vehicle, &output), 0);
  EXPECT_NE(output.find("needs the operator role"), std::string::npos) << output;
  EXPECT_NE(output.find("gRPC code 7"), std::string::npos) << output;  // PERMISSION_DENIED
  EXPECT_NE(test::RunCommand(client + "reload" + vehicle, &output), 0);
  EXPECT_NE(output.find("ReloadMap: credential"), std::string::npos) << output;
  EXPECT_NE(output.find("needs the operator role"), std::string::npos) << output;
  EXPECT_EQ(test::RunCommand(client + "stats" + tls + " --token-file " + dir + "/operator.token", &output), 0)
      << output;
  EXPECT_EQ(test::RunCommand(client + "reload" + tls + " --token-file " + dir + "/operator.token", &output), 0)
      << output;
  EXPECT_NE(output.find("generation 2"), std::string::npos) << output;
  const std::string query = " --query " + test::GetSmallWorld().folder + "/queries/sunny --max-frames 2 --speed 0 --linger 0.2 --out-dir " + dir;
  EXPECT_EQ(test::RunCommand(client + "session --vehicle car-1" + query + vehicle, &output), 0) << output;
  EXPECT_NE(test::RunCommand(client + "session --vehicle car-2" + query + vehicle, &output), 0);
  EXPECT_NE(output.find("may not act for vehicle 'car-2'"), std::string::npos) << output;
  // A new credential, picked up on SIGHUP.
  NewToken(tokens, "car-9", "vehicle", dir + "/car-9.token");
  const std::string car9 = tls + " --token-file " + dir + "/car-9.token";
  EXPECT_NE(test::RunCommand(client + "map-info" + car9, &output), 0);
  kill(server.pid, SIGHUP);
  bool reloaded = false;
  for (int i = 0; i < 50 && !reloaded; ++i) {
    reloaded = test::RunCommand(client + "map-info" + car9, &output) == 0;
    if (!reloaded) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_TRUE(reloaded) << output << ReadAll(server.log);
  EXPECT_EQ(test::RunCommand(client + "session --vehicle car-9" + query + car9, &output), 0) << output;
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 15), 0) << ReadAll(server.log);
}

// Mutual TLS: a client without a certificate signed by the client CA cannot connect; with one,
// its common name stands for its vehicle (no token needed), and for that vehicle only.
TEST_F(ServerTest, MutualTlsCertificateStandsForTheVehicle) {
  const TestPki& pki = GetPki();
  const std::string dir = test::MakeTempDir("mtls");
  OwnServer server = StartOwnServer({"--tls-cert", pki.server_cert, "--tls-key", pki.server_key,
                                     "--tls-client-ca", pki.ca, "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  const std::string client = test::BinDir() + "/client/rigloc-client ";
  const std::string tls = " --server " + server.address + " --timeout 5 --tls-ca " + pki.ca;
  const std::string with_cert = tls + " --tls-cert " + pki.client_cert + " --tls-key " + pki.client_key;
  std::string output;
  EXPECT_NE(test::RunCommand(client + "health" + tls, &output), 0) << output;  // no client certificate
  EXPECT_EQ(test::RunCommand(client + "map-info" + with_cert, &output), 0) << output;
  const std::string query = " --query " + test::GetSmallWorld().folder + "/queries/sunny --max-frames 2 --speed 0 --linger 0.2 --out-dir " + dir;
  EXPECT_EQ(test::RunCommand(client + "session --vehicle car-1" + query + with_cert, &output), 0) << output;
  EXPECT_NE(test::RunCommand(client + "session --vehicle car-2" + query + with_cert, &output), 0);
  EXPECT_NE(output.find("may not act for vehicle 'car-2'"), std::string::npos) << output;
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 15), 0) << ReadAll(server.log);
}

// A second server on a port in use fails to start (SO_REUSEPORT off) instead of sharing it.
TEST_F(ServerTest, ASecondServerOnTheSamePortFails) {
  std::string output;
  const int code = test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --map " +
                                        test::GetSmallWorld().map_path + " --listen " + address_,
                                    &output);
  EXPECT_EQ(code, 2) << output;
  EXPECT_NE(output.find("cannot listen on " + address_), std::string::npos) << output;
  ExpectHealthy();
}

// The bytes of Localize requests in flight are bounded: with room for one request, eight at once
// get OK or RESOURCE_EXHAUSTED naming --max-inflight-mb, never anything else, and the server
// goes on.
TEST_F(ServerTest, InflightRequestBytesAreBounded) {
  v1::LocalizeRequest request = GoodRequest();
  // Pad the frame to ~0.7 MiB with copies of its features (still a valid request).
  auto* camera = request.mutable_frame()->mutable_cameras(0);
  const auto keypoints = camera->keypoints();
  const std::string descriptors = camera->descriptors();
  while (request.ByteSizeLong() < (700u << 10)) {
    camera->mutable_keypoints()->Add(keypoints.begin(), keypoints.end());
    camera->mutable_descriptors()->append(descriptors);
  }
  OwnServer server = StartOwnServer({"--max-message-mb", "1", "--max-inflight-mb", "1", "--threads", "1",
                                     "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  grpc::ChannelArguments arguments;
  arguments.SetMaxSendMessageSize(64 << 20);
  auto stub = v1::Localization::NewStub(
      grpc::CreateCustomChannel(server.address, grpc::InsecureChannelCredentials(), arguments));
  std::atomic<int> ok{0}, refused{0}, other{0};
  std::vector<std::thread> clients;
  for (int k = 0; k < 8; ++k)
    clients.emplace_back([&] {
      grpc::ClientContext context;
      context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
      v1::LocalizeResponse response;
      const grpc::Status status = stub->Localize(&context, request, &response);
      if (status.ok()) ++ok;
      else if (status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED &&
               status.error_message().find("--max-inflight-mb") != std::string::npos) ++refused;
      else ++other;
    });
  for (auto& client : clients) client.join();
  EXPECT_GE(ok.load(), 1);
  EXPECT_GE(refused.load(), 1);
  EXPECT_EQ(other.load(), 0);
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 15), 0) << ReadAll(server.log);
}

// The unary load mode: eight clients at once, every call answered OK (queued, not refused).
TEST_F(ServerTest, UnaryLoadHasNoRefusals) {
  std::string output;
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client load --server " + address_ +
                                 " --query " + test::GetSmallWorld().folder +
                                 "/queries/sunny --unary 1,8 --calls-per-client 3",
                             &output),
            0)
      << output;
  for (const std::string row : {"       1       3       3       0 |", "       8      24      24       0 |"})
    EXPECT_NE(output.find(row), std::string::npos) << output;
}

}  // namespace
}  // namespace rigloc

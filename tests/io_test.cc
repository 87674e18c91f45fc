#include <gtest/gtest.h>

#include <cstring>
#include <sqlite3.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "core/io/binary_io.h"
#include "core/io/colmap_database.h"
#include "core/io/colmap_model.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/io/vio_twist.h"
#include "core/util/error.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

// Runs f and checks that it throws InputError whose message contains every fragment.
using test::ExpectInputError;

ColmapModel SmallModel() {
  ColmapModel model;
  Camera camera;
  camera.model = CameraModelId::kOpenCVFisheye;
  camera.width = 640;
  camera.height = 480;
  camera.params = {200, 201, 320, 240, 0.01, 0.002, -0.001, 0.0001};
  model.cameras[3] = camera;
  for (uint32_t id : {5u, 9u}) {
    ColmapImage image;
    image.image_id = id;
    image.camera_id = 3;
    image.name = "cam/" + std::to_string(id) + ".png";
    image.cam_from_world = Rigid3d(Eigen::Quaterniond(0.9, 0.1, -0.2, 0.3), {1, -2, 3.5 + id});
    image.points2D = {{{10.5, 20.25}, 1}, {{30, 40}, kInvalidPoint3DId}, {{50, 60}, 2}};
    model.images[id] = image;
  }
  ColmapPoint3D point;
  point.xyz = {1.5, -2.25, 10};
  point.track = {{5, 0}, {9, 0}};
  model.points3D[1] = point;
  point.xyz = {-3, 2, 12};
  point.track = {{5, 2}, {9, 2}};
  model.points3D[2] = point;
  return model;
}

void ExpectSameModel(const ColmapModel& a, const ColmapModel& b) {
  ASSERT_EQ(a.cameras.size(), b.cameras.size());
  ASSERT_EQ(a.images.size(), b.images.size());
  ASSERT_EQ(a.points3D.size(), b.points3D.size());
  for (const auto& [id, camera] : a.cameras) {
    EXPECT_EQ(camera.model, b.cameras.at(id).model);
    EXPECT_EQ(camera.params, b.cameras.at(id).params);
  }
  for (const auto& [id, image] : a.images) {
    const auto& other = b.images.at(id);
    EXPECT_EQ(image.name, other.name);
    EXPECT_LT(RotationAngle(image.cam_from_world.rotation, other.cam_from_world.rotation), 1e-12);
    EXPECT_LT((image.cam_from_world.translation - other.cam_from_world.translation).norm(), 1e-12);
    ASSERT_EQ(image.points2D.size(), other.points2D.size());
    for (size_t i = 0; i < image.points2D.size(); ++i) {
      EXPECT_EQ(image.points2D[i].xy, other.points2D[i].xy);
      EXPECT_EQ(image.points2D[i].point3D_id, other.points2D[i].point3D_id);
    }
  }
  for (const auto& [id, point] : a.points3D) {
    EXPECT_EQ(point.xyz, b.points3D.at(id).xyz);
    ASSERT_EQ(point.track.size(), b.points3D.at(id).track.size());
  }
}

TEST(ColmapModelTest, TextRoundTrip) {
  const std::string dir = test::MakeTempDir("model-text");
  const ColmapModel model = SmallModel();
  WriteColmapModelText(model, dir);
  ExpectSameModel(model, ReadColmapModel(dir));
}

TEST(ColmapModelTest, BinaryRoundTrip) {
  const std::string dir = test::MakeTempDir("model-bin");
  const ColmapModel model = SmallModel();
  WriteColmapModelBinary(model, dir);
  ExpectSameModel(model, ReadColmapModel(dir));
}

TEST(ColmapModelTest, BadModelsGiveClearErrors) {
  ExpectInputError([] { ReadColmapModel("/nonexistent/model"); }, {"/nonexistent/model", "not a folder"});
  const std::string dir = test::MakeTempDir("model-bad");
  ExpectInputError([&] { ReadColmapModel(dir); }, {"neither cameras.bin nor cameras.txt"});
  ColmapModel model = SmallModel();
  WriteColmapModelText(model, dir);
  // A truncated binary model.
  const std::string bin = test::MakeTempDir("model-trunc");
  WriteColmapModelBinary(model, bin);
  const std::string images = ReadFileBytes(bin + "/images.bin");
  WriteFileAtomically(bin + "/images.bin", images.substr(0, images.size() - 7));
  ExpectInputError([&] { ReadColmapModel(bin); }, {"images.bin", "truncated"});
  // A keypoint count that wraps around when multiplied by the 24 bytes of a keypoint (found by
  // fuzz_colmap_model: it passed the size check and the allocation threw std::length_error).
  {
    std::string wrapped = images;
    const size_t at = 8 + 4 + 7 * 8 + 4 + model.images.begin()->second.name.size() + 1;
    const uint64_t huge = (1ull << 62) + 1;  // 24 * huge == 24 (mod 2^64)
    std::memcpy(&wrapped[at], &huge, sizeof(huge));
    WriteFileAtomically(bin + "/images.bin", wrapped);
    ExpectInputError([&] { ReadColmapModel(bin); }, {"images.bin", "claims 4611686018427387905 keypoints"});
    WriteFileAtomically(bin + "/images.bin", images);
  }
  // A camera width beyond int (was truncated silently to 640).
  {
    std::string cameras = ReadFileBytes(bin + "/cameras.bin");
    const uint64_t width = (1ull << 32) + 640;
    std::memcpy(&cameras[8 + 4 + 4], &width, sizeof(width));
    WriteFileAtomically(bin + "/cameras.bin", cameras);
    ExpectInputError([&] { ReadColmapModel(bin); }, {"cameras.bin", "4294967936 x"});
  }
  // A quaternion that is not unit (was normalized silently), in text and in binary.
  {
    ColmapModel scaled = model;
    scaled.images.begin()->second.cam_from_world.rotation.coeffs() *= 1.4;
    const std::string text = test::MakeTempDir("model-quat");
    WriteColmapModelText(scaled, text);
    ExpectInputError([&] { ReadColmapModel(text); }, {"images.txt:", "norm 1.4", "unit quaternion"});
    const std::string binary = test::MakeTempDir("model-quat-bin");
    WriteColmapModelBinary(scaled, binary);
    ExpectInputError([&] { ReadColmapModel(binary); }, {"images.bin", "norm 1.4", "unit quaternion"});
  }
  // A track that names a keypoint that does not exist.
  model.points3D[1].track.push_back({5, 99});
  WriteColmapModelText(model, dir);
  ExpectInputError([&] { ReadColmapModel(dir); }, {"point3D 1", "keypoint 99"});
  // A malformed line.
  std::ofstream(dir + "/cameras.txt") << "1 PINHOLE 640 abc 1 1 1 1\n";
  ExpectInputError([&] { ReadColmapModel(dir); }, {"cameras.txt:1", "HEIGHT", "abc"});
}

TEST(ColmapModelTest, ReadsStrechaModelWithEmptyPointLines) {
  const fs::path shared = fs::path(RIGLOC_SOURCE_DIR) / ".." / "shared" / "data" / "strecha" / "fountain-P11";
  if (!fs::exists(shared)) GTEST_SKIP() << "shared data not found at " << shared;
  const ColmapModel model = ReadColmapModel(shared.string());
  EXPECT_EQ(model.cameras.size(), 1u);
  EXPECT_EQ(model.images.size(), 11u);
  EXPECT_TRUE(model.points3D.empty());
  EXPECT_EQ(model.images.at(1).name, "0000.jpg");
  EXPECT_EQ(model.cameras.at(1).model, CameraModelId::kPinhole);
}

TEST(ColmapDatabaseTest, RoundTripAndErrors) {
  const std::string dir = test::MakeTempDir("db");
  const std::string path = dir + "/database.db";
  FeatureSet features;
  features.keypoints = {1.5f, 2.5f, 3.5f, 4.5f};
  features.descriptors.resize(2 * 128);
  for (size_t i = 0; i < features.descriptors.size(); ++i) features.descriptors[i] = i % 251;
  {
    ColmapDatabase db = ColmapDatabase::Create(path);
    Camera camera;
    camera.width = 10;
    camera.height = 10;
    camera.params = {5, 5, 5, 5};
    const uint32_t camera_id = db.WriteCamera(camera);
    const uint32_t image_id = db.WriteImage("a.png", camera_id);
    db.WriteFeatures(image_id, features);
  }
  const ColmapDatabase db = ColmapDatabase::OpenReadOnly(path);
  const auto images = db.ReadImages();
  ASSERT_EQ(images.size(), 1u);
  EXPECT_EQ(images[0].name, "a.png");
  const FeatureSet read = db.ReadFeatures(images[0].image_id);
  EXPECT_EQ(read.keypoints, features.keypoints);
  EXPECT_EQ(read.descriptors, features.descriptors);
  ExpectInputError([&] { db.ReadFeatures(77); }, {"image 77", "no keypoints"});

  // Descriptors that are not 128-D.
  sqlite3* raw = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &raw), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(raw, "UPDATE descriptors SET cols = 64, rows = 4", nullptr, nullptr, nullptr),
            SQLITE_OK);
  sqlite3_close(raw);
  const ColmapDatabase changed = ColmapDatabase::OpenReadOnly(path);
  ExpectInputError([&] { changed.ReadFeatures(images[0].image_id); },
                   {"descriptor size is 64", "128"});

  ExpectInputError([&] { ColmapDatabase::OpenReadOnly(dir + "/missing.db"); },
                   {"missing.db", "does not exist"});
  std::ofstream(dir + "/junk.db") << "this is not sqlite";
  ExpectInputError([&] { ColmapDatabase::OpenReadOnly(dir + "/junk.db"); }, {"junk.db"});
}

RigCalibration SmallRig() {
  RigCalibration rig;
  for (int c = 0; c < 2; ++c) {
    RigCamera camera;
    camera.name = "cam" + std::to_string(c);
    camera.camera.width = 640;
    camera.camera.height = 480;
    camera.camera.params = {300, 300, 320, 240};
    camera.cam_from_rig = Rigid3d(Eigen::Quaterniond(1, 0, c * 0.5, 0), {c * 0.3, 0, 0});
    rig.cameras.push_back(camera);
  }
  return rig;
}

TEST(QueryFormatTest, RoundTripAndCorruption) {
  const std::string dir = test::MakeTempDir("query");
  const RigCalibration rig = SmallRig();
  WriteRigCalibration(dir + "/rig.txt", rig);
  const RigCalibration read_rig = ReadRigCalibration(dir + "/rig.txt");
  ASSERT_EQ(read_rig.cameras.size(), 2u);
  EXPECT_EQ(read_rig.cameras[1].name, "cam1");
  EXPECT_LT(RotationAngle(read_rig.cameras[1].cam_from_rig.rotation, rig.cameras[1].cam_from_rig.rotation), 1e-8);

  std::vector<RigFrame> frames(3);
  for (size_t f = 0; f < frames.size(); ++f) {
    frames[f].timestamp = 0.5 * f;
    frames[f].cameras.resize(2);
    frames[f].cameras[0].keypoints = {1, 2, 3, 4};
    frames[f].cameras[0].descriptors.assign(256, static_cast<uint8_t>(f));
  }
  WriteRigFrames(dir + "/frames.bin", 2, frames);
  const auto read = ReadRigFrames(dir + "/frames.bin", 2);
  ASSERT_EQ(read.size(), 3u);
  EXPECT_EQ(read[2].cameras[0].descriptors, frames[2].cameras[0].descriptors);
  EXPECT_EQ(read[1].cameras[1].size(), 0u);

  ExpectInputError([&] { ReadRigFrames(dir + "/frames.bin", 3); }, {"2 cameras but the rig has 3"});
  std::string bytes = ReadFileBytes(dir + "/frames.bin");
  bytes[40] ^= 0x5A;
  WriteFileAtomically(dir + "/bad.bin", bytes);
  ExpectInputError([&] { ReadRigFrames(dir + "/bad.bin", 2); }, {"bad.bin", "checksum"});
  WriteFileAtomically(dir + "/short.bin", bytes.substr(0, 100));
  ExpectInputError([&] { ReadRigFrames(dir + "/short.bin", 2); }, {"short.bin", "truncated"});
  WriteFileAtomically(dir + "/magic.bin", "XXXX" + bytes.substr(4));
  ExpectInputError([&] { ReadRigFrames(dir + "/magic.bin", 2); }, {"magic"});

  std::ofstream(dir + "/bad_rig.txt") << "0 cam0 1 0 0 0 0 0 0 PINHOLE 640 480 300 300 320\n";
  ExpectInputError([&] { ReadRigCalibration(dir + "/bad_rig.txt"); },
                   {"PINHOLE takes 4 parameters, got 3"});
  std::ofstream(dir + "/bad_rig2.txt") << "1 cam0 1 0 0 0 0 0 0 PINHOLE 640 480 300 300 320 240\n";
  ExpectInputError([&] { ReadRigCalibration(dir + "/bad_rig2.txt"); }, {"INDEX must be 0"});

  RigFrame bad = frames[0];
  bad.cameras[0].keypoints[1] = std::nanf("");
  ExpectInputError([&] { CheckRigFrame(bad, rig, "frame 0"); }, {"frame 0 camera 0", "not finite"});
  bad = frames[0];
  bad.cameras[0].descriptors.pop_back();
  ExpectInputError([&] { CheckRigFrame(bad, rig, "frame 0"); }, {"descriptor bytes"});
}

TEST(QueryFormatTest, GpsAndVioRoundTrip) {
  const std::string dir = test::MakeTempDir("gpsvio");
  std::vector<GpsPrior> gps = {{1.0, {1, 2, 3}, 0.25, 10, 0.087}};
  WriteGpsPriors(dir + "/gps.txt", gps);
  const auto read_gps = ReadGpsPriors(dir + "/gps.txt");
  ASSERT_EQ(read_gps.size(), 1u);
  EXPECT_NEAR(read_gps[0].heading, 0.25, 1e-6);
  EXPECT_NEAR(read_gps[0].sigma_heading, 0.087, 1e-5);
  std::vector<VioMotion> vio = {{0.0, 1.0 / 30, Rigid3d(Eigen::Quaterniond(1, 0, 0, 0.01), {0.3, 0, 0}), 0.005, 2e-4}};
  WriteVioMotions(dir + "/vio.txt", vio);
  const auto read_vio = ReadVioMotions(dir + "/vio.txt");
  ASSERT_EQ(read_vio.size(), 1u);
  EXPECT_NEAR(read_vio[0].prev_rig_from_curr_rig.translation.x(), 0.3, 1e-9);
  std::ofstream(dir + "/bad_vio.txt") << "1.0 0.5 0 0 0 1 0 0 0 0.1 0.1\n";
  ExpectInputError([&] { ReadVioMotions(dir + "/bad_vio.txt"); }, {"bad_vio.txt:1", "T_CURR is before T_PREV"});
}

TEST(TumTest, RoundTripAndBadLines) {
  const std::string dir = test::MakeTempDir("tum");
  std::vector<StampedPose> poses = {{1.25, Rigid3d(Eigen::Quaterniond(0.5, 0.5, -0.5, 0.5), {1, 2, 3})}};
  WriteTumFile(dir + "/a.txt", poses);
  const auto read = ReadTumFile(dir + "/a.txt");
  ASSERT_EQ(read.size(), 1u);
  EXPECT_DOUBLE_EQ(read[0].timestamp, 1.25);
  EXPECT_LT(RotationAngle(read[0].world_from_rig.rotation, poses[0].world_from_rig.rotation), 1e-8);
  std::ofstream(dir + "/b.txt") << "1 2 3\n";
  ExpectInputError([&] { ReadTumFile(dir + "/b.txt"); }, {"b.txt:1", "8 fields"});
  ExpectInputError([&] { ReadTumFile(dir + "/none.txt"); }, {"none.txt", "cannot open"});
}

TEST(TumTest, CovarianceFileRoundTripAndBadLines) {
  const std::string dir = test::MakeTempDir("covariance");
  Eigen::Matrix<double, 6, 6> a = Eigen::Matrix<double, 6, 6>::Random();
  const Eigen::Matrix<double, 6, 6> covariance = a * a.transpose() * 1e-4;
  WriteCovarianceFile(dir + "/c.txt", {{2.5, covariance}});
  const auto read = ReadCovarianceFile(dir + "/c.txt");
  ASSERT_EQ(read.size(), 1u);
  EXPECT_DOUBLE_EQ(read[0].timestamp, 2.5);
  EXPECT_LT((read[0].covariance - covariance).cwiseAbs().maxCoeff(), 1e-12);
  std::ofstream(dir + "/short.txt") << "1 2 3\n";
  ExpectInputError([&] { ReadCovarianceFile(dir + "/short.txt"); }, {"short.txt:1", "37 fields"});
  std::string line = "1";
  for (int k = 0; k < 36; ++k) line += k == 1 ? " 5" : " 0";  // (0, 1) = 5, (1, 0) = 0
  std::ofstream(dir + "/asymmetric.txt") << line << "\n";
  ExpectInputError([&] { ReadCovarianceFile(dir + "/asymmetric.txt"); }, {"asymmetric.txt:1", "not symmetric"});
  line = "1 nan";
  for (int k = 1; k < 36; ++k) line += " 0";
  std::ofstream(dir + "/nan.txt") << line << "\n";
  ExpectInputError([&] { ReadCovarianceFile(dir + "/nan.txt"); }, {"nan.txt:1"});
  ExpectInputError([&] { ReadCovarianceFile(dir + "/none.txt"); }, {"none.txt", "cannot open"});
}

// The VIO's twist at an instant (issue 22, exposure timing): a rig turning at a constant rate
// and speed, its VIO at 30 Hz with white noise, gives back its velocity in its own frame (not
// the window's first motion's) and its turn rate; the sigmas follow the VIO's; nothing is
// made up across a gap or far from the motions.
TEST(VioTwistTest, ConstantTwistIsRecoveredInTheRigsFrameWithItsSigma) {
  const Eigen::Vector3d v(10, 0.5, 0), w(0, 0, 0.4);
  const double step = 1.0 / 30;
  std::mt19937_64 rng(3);
  std::normal_distribution<double> normal(0, 1);
  std::vector<VioMotion> motions;
  for (int k = 0; k < 90; ++k) {
    // The exact motion of a constant twist over one step, integrated in fine substeps.
    Rigid3d prev_from_curr;
    for (int i = 0; i < 100; ++i) {
      const double h = step / 100;
      prev_from_curr = prev_from_curr *
                       Rigid3d(Eigen::Quaterniond(Eigen::AngleAxisd(w.norm() * h, w.normalized())), h * v);
    }
    const double sigma_t = k < 45 ? 0.0 : 0.005;
    for (int i = 0; i < 3; ++i) prev_from_curr.translation[i] += sigma_t * normal(rng);
    motions.push_back({k * step, (k + 1) * step, prev_from_curr, sigma_t, 0.0});
  }
  const std::optional<RigTwist> exact = VioTwistAt(motions, 0.75);
  ASSERT_TRUE(exact.has_value());
  EXPECT_NEAR((exact->velocity - v).norm(), 0.0, 0.02) << exact->velocity.transpose();
  EXPECT_NEAR((exact->angular_velocity - w).norm(), 0.0, 1e-6);
  EXPECT_EQ(exact->sigma_velocity, 0.0);
  const std::optional<RigTwist> noisy = VioTwistAt(motions, 2.2);
  ASSERT_TRUE(noisy.has_value());
  EXPECT_NEAR((noisy->velocity - v).norm(), 0.0, 0.15) << noisy->velocity.transpose();
  // 12-13 motions of 5 mm over ~0.4 s: about 0.04 m/s per axis.
  EXPECT_GT(noisy->sigma_velocity, 0.02);
  EXPECT_LT(noisy->sigma_velocity, 0.07);
  // At the end of the VIO the window is one-sided; still the rig's own velocity.
  const std::optional<RigTwist> end = VioTwistAt(motions, 1.45);
  ASSERT_TRUE(end.has_value());
  EXPECT_NEAR((end->velocity - v).norm(), 0.0, 0.15);
  EXPECT_FALSE(VioTwistAt(motions, 10.0).has_value());
  EXPECT_FALSE(VioTwistAt(std::vector<VioMotion>{}, 0.0).has_value());
  // A gap right after the first motion: only that one motion counts.
  std::vector<VioMotion> gapped = {motions[0], motions[40]};
  const std::optional<RigTwist> before_gap = VioTwistAt(gapped, 0.0);
  ASSERT_TRUE(before_gap.has_value());
  EXPECT_NEAR(before_gap->velocity.x(), v.x(), 0.2);
}

TEST(VioTwistTest, ExposureTimingFileRoundTripsAndBadOnesAreNamed) {
  const std::string dir = test::MakeTempDir("exposure");
  const std::string path = dir + "/exposure_timing.txt";
  WriteExposureTiming(path, {0.0335, 0.0253});
  const ExposureTiming timing = ReadExposureTiming(path);
  EXPECT_NEAR(timing.delay_mean_s, 0.0335, 1e-9);
  EXPECT_NEAR(timing.delay_sigma_s, 0.0253, 1e-9);
  auto bad = [&](const std::string& text, const std::string& fragment) {
    std::ofstream(path) << text;
    test::ExpectInputError([&] { ReadExposureTiming(path); }, {"exposure_timing.txt", fragment});
  };
  bad("0.01\n", "DELAY_MEAN_S DELAY_SIGMA_S");
  bad("0.01 0.02\n0.01 0.02\n", "one line");
  bad("-0.01 0.02\n", "[0, 1] seconds");
  bad("0.01 5\n", "[0, 1] seconds");
  bad("0.01 abc\n", "DELAY_SIGMA_S");
}

}  // namespace
}  // namespace rigloc

// Real photos (../shared/data/strecha/fountain-P11): mapping with known poses through COLMAP 3.8,
// queries from COLMAP's extractor, localization of single images and virtual rigs.
#include <gtest/gtest.h>

#include <filesystem>
#include <csignal>
#include <fstream>
#include <sstream>

#include "core/eval/rig_perturbation.h"
#include "core/io/colmap_database.h"
#include "core/localizer/localizer.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/mapping/colmap_cli.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "tests/server_process.h"
#include "tests/test_support.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

fs::path Scene() {
  return fs::path(RIGLOC_SOURCE_DIR) / ".." / "shared" / "data" / "strecha" / "fountain-P11";
}

bool HaveColmap(std::string* output) {
  return test::RunCommand("colmap help", output) == 0;
}

// Map from the even images, localize the odd ones alone and as rigs of 2 and 3.
TEST(RealImagesTest, FountainMappedWithKnownPosesLocalizesHeldOutImagesAndRigs) {
  if (!fs::exists(Scene())) GTEST_SKIP() << "shared data not found at " << Scene();
  std::string output;
  ASSERT_TRUE(HaveColmap(&output)) << "COLMAP (Debian package colmap) is needed: " << output;
  const ColmapModel model = ReadColmapModel(Scene().string());
  const std::string work = test::MakeTempDir("fountain");
  const std::string images = (Scene() / "images").string();
  ColmapModel map_model;
  map_model.cameras = model.cameras;
  std::vector<const ColmapImage*> queries;
  for (const auto& [id, image] : model.images) {
    if (std::stoi(image.name.substr(0, 4)) % 2 == 0) map_model.images[id] = image;
    else queries.push_back(&image);
  }
  ASSERT_EQ(queries.size(), 5u);
  ColmapCliOptions colmap;
  const KnownPoseMapping mapping = MapWithKnownPoses(colmap, map_model, images, work + "/map");
  EXPECT_GT(mapping.num_points, 2000u);
  // The model's images carry the database's ids, whatever order COLMAP numbered them in.
  const ColmapModel sparse = ReadColmapModel(mapping.sparse_dir);
  for (const DatabaseImage& image : ColmapDatabase::OpenReadOnly(mapping.database_path).ReadImages()) {
    ASSERT_TRUE(sparse.images.count(image.image_id)) << image.name;
    EXPECT_EQ(sparse.images.at(image.image_id).name, image.name);
  }
  // The ground truth against a free bundle adjustment of the map images (issue 22): millimetres,
  // not zero (the images see the reference's own error), not centimetres.
  const PoseAgreement agreement = MeasurePoseAgreement(colmap, mapping.sparse_dir, map_model, work + "/map");
  std::printf("fountain ground truth against the images: %.2f mm, %.4f deg per axis\n",
              1e3 * agreement.sigma_position_m, agreement.sigma_rotation_rad * 180 / M_PI);
  EXPECT_EQ(agreement.images, map_model.images.size());
  EXPECT_GT(agreement.sigma_position_m, 1e-5);
  EXPECT_LT(agreement.sigma_position_m, 0.01);
  EXPECT_LT(agreement.sigma_rotation_rad, 0.2 * M_PI / 180);
  EXPECT_NEAR(agreement.scale, 1.0, 0.01);
  MapBuilderOptions builder;
  builder.num_words = 512;
  const Map map = BuildMap(mapping.sparse_dir, mapping.database_path, builder);
  const std::string query_db = work + "/query.db";
  std::vector<std::pair<std::string, Camera>> query_images;
  for (const ColmapImage* image : queries) query_images.push_back({image->name, model.cameras.at(image->camera_id)});
  ExtractFeatures(colmap, query_db, images, query_images, work + "/query");

  LocalizerOptions options;
  options.guided_refinement = true;
  const Localizer localizer(map, options);
  // A right virtual rig is as right as the reference's poses (MeasurePoseAgreement above: a
  // few millimetres, hundredths of a degree), which the calibration check can find significant
  // among hundreds of sub-pixel matches: a map rebuilt by COLMAP (its triangulation differs
  // run to run) once rejected one rig of 2 and one of 3 sharing a pair of images, and an
  // entry-P10 rig was named at F = 5.5 (the check's bound 4.6) with its first camera's 126
  // matches all explained by the rig pose. Such a rejection is safe (no pose); allowed once
  // per rig size, with the check's reason, never a wrong pose.
  for (size_t rig_size : {1, 2, 3}) {
    size_t good = 0, total = 0, checked_out = 0;
    for (size_t first = 0; first + rig_size <= queries.size(); ++first) {
      const std::vector<const ColmapImage*> images(queries.begin() + first,
                                                   queries.begin() + first + rig_size);
      const RigCalibration rig = VirtualRig(model, images);
      const Rigid3d world_from_rig = images.front()->cam_from_world.Inverse();  // ground truth
      std::vector<std::string> names;
      for (const ColmapImage* image : images) names.push_back(image->name);
      const LocalizationResult result =
          localizer.Localize(rig, FramesFromDatabase(query_db, {{0.0, names}}).front());
      ++total;
      if (!result.success()) {
        std::printf("rig of %zu from %s: not localized (%s)\n", rig_size, names[0].c_str(), result.reason.c_str());
        checked_out += result.status == LocalizationStatus::kRejected && !result.calibration_suspects.empty();
        continue;
      }
      const double rotation = RotationAngle(result.world_from_rig().rotation, world_from_rig.rotation);
      const double position = (result.world_from_rig().translation - world_from_rig.translation).norm();
      std::printf("rig of %zu from %s: %.3f deg, %.4f m, %zu inliers\n", rig_size, names[0].c_str(),
                  rotation * 180 / M_PI, position, result.stats.num_inliers);
      good += rotation < 2 * M_PI / 180 && position < 0.25;
    }
    EXPECT_EQ(good + checked_out, total) << "rigs of " << rig_size;
    EXPECT_LE(checked_out, 1u) << "rigs of " << rig_size;
  }

  // Wrong calibrations (issue 23): the last camera of each rig of 2 and 3 shifted, rotated or
  // swapped is never LOCALIZED more than 0.25 m or 2 deg off, with or without guided
  // refinement; with it (every feature matched, so every camera used: without it a rig of 3 is
  // often accepted on its first two cameras) a 3-camera rig with a camera moved names it, in at
  // least a third of the rigs (below).
  const Localizer plain(map, LocalizerOptions());
  const size_t images_per_rig_3 = queries.size() + 1 - 3;  // rigs of 3 per perturbation
  size_t moved_trials = 0, moved_named = 0;
  for (const Localizer* used : {&plain, &localizer})
  for (const RigPerturbation& perturbation : StandardRigPerturbations())
    for (size_t rig_size : {2, 3}) {
      size_t localized = 0, named = 0, checked_out = 0;
      for (size_t first = 0; first + rig_size <= queries.size(); ++first) {
        const std::vector<const ColmapImage*> images(queries.begin() + first,
                                                     queries.begin() + first + rig_size);
        const uint32_t wrong = static_cast<uint32_t>(rig_size - 1);
        const RigCalibration rig = Perturb(VirtualRig(model, images), perturbation, wrong);
        const Rigid3d world_from_rig = images.front()->cam_from_world.Inverse();
        std::vector<std::string> names;
        for (const ColmapImage* image : images) names.push_back(image->name);
        const LocalizationResult result =
            used->Localize(rig, FramesFromDatabase(query_db, {{0.0, names}}).front());
        for (uint32_t c : result.calibration_suspects) named += IsPerturbed(rig, perturbation, wrong, c);
        if (!result.success()) {
          checked_out += result.status == LocalizationStatus::kRejected && !result.calibration_suspects.empty();
          continue;
        }
        ++localized;
        const double rotation = RotationAngle(result.world_from_rig().rotation, world_from_rig.rotation);
        const double position = (result.world_from_rig().translation - world_from_rig.translation).norm();
        EXPECT_LT(position, 0.25) << perturbation.Name() << ", rig of " << rig_size << " from "
                                  << names[0] << (used == &plain ? "" : " +g") << ": " << result.reason;
        EXPECT_LT(rotation, 2 * M_PI / 180) << perturbation.Name() << ", rig of " << rig_size;
      }
      const char* how = used == &plain ? "" : " +g";
      std::printf("%-20s rig of %zu%s: %zu localized, the wrong camera named %zu times\n",
                  perturbation.Name().c_str(), rig_size, how, localized, named);
      if (perturbation.Name() == "right") {  // (a right rig checked out: see above)
        EXPECT_EQ(named, 0u);
        EXPECT_EQ(localized + checked_out, queries.size() + 1 - rig_size);
        EXPECT_LE(checked_out, 1u);
      }
      const bool moved = perturbation.Name().rfind("shift", 0) == 0 || perturbation.Name().rfind("rotate", 0) == 0;
      if (moved && rig_size == 3 && used == &localizer) {
        moved_trials += images_per_rig_3;
        moved_named += named;
      }
    }
  // With guided refinement, the moved (shifted or rotated) camera of a 3-camera rig is named in
  // at least a third of the rigs (8, 9, 10 and 8 of 15 in four runs). Not per perturbation: the
  // map differs from run to run (COLMAP's bundle_adjuster takes no thread count; probably the
  // order of its Ceres threads' sums), and the 0.5 m shift alone was named 0, 2, 3 and 2 times
  // of 3 in those runs (0 failed a fresh-clone run of the test command).
  EXPECT_GE(3 * moved_named, moved_trials) << moved_named << " of " << moved_trials;

  // A vehicle's client that starts from camera images (rigloc-client localize --images: SIFT
  // with OpenCV, core/features/sift.h) against a server holding this map: single images and a
  // rig of 2 within 2 deg / 0.25 m.
  const std::string map_path = work + "/fountain.rlm";
  WriteMapFile(map_path, map);
  OwnServer server = StartOwnServer({}, "127.0.0.1:0", map_path);
  ASSERT_GT(server.port, 0) << ReadAll(server.log);
  size_t good = 0, total = 0;
  for (size_t first = 0; first < queries.size(); ++first)
    for (size_t rig_size : {1, 2}) {
      if (first + rig_size > queries.size() || (rig_size == 2 && first % 2 == 1)) continue;
      const std::vector<const ColmapImage*> rig_images(queries.begin() + first,
                                                       queries.begin() + first + rig_size);
      const std::string rig_path = work + "/client_rig.txt";
      WriteRigCalibration(rig_path, VirtualRig(model, rig_images));
      std::string list;
      for (const ColmapImage* image : rig_images) list += (list.empty() ? "" : ",") + images + "/" + image->name;
      std::string output;
      const int code = test::RunCommand(test::BinDir() + "/client/rigloc-client localize --server " +
                                            server.address + " --rig " + rig_path + " --images " + list,
                                        &output);
      ++total;
      if (code != 0) {
        ADD_FAILURE() << "rigloc-client localize " << list << ": " << output;
        continue;
      }
      const std::vector<std::string> lines = [&] {
        std::vector<std::string> out;
        std::istringstream stream(output);
        for (std::string line; std::getline(stream, line);) out.push_back(line);
        return out;
      }();
      std::vector<double> tum;
      std::istringstream last(lines.back());
      for (double value; last >> value;) tum.push_back(value);
      ASSERT_EQ(tum.size(), 8u) << output;
      const Rigid3d truth = rig_images.front()->cam_from_world.Inverse();
      const Eigen::Vector3d position(tum[1], tum[2], tum[3]);
      const Eigen::Quaterniond rotation(tum[7], tum[4], tum[5], tum[6]);
      const double error = (position - truth.translation).norm();
      const double angle = RotationAngle(rotation, truth.rotation);
      std::printf("rigloc-client localize, %zu image(s) from %s: %.4f m, %.3f deg\n", rig_size,
                  rig_images.front()->name.c_str(), error, angle * 180 / M_PI);
      good += error < 0.25 && angle < 2 * M_PI / 180;
    }
  EXPECT_EQ(good, total);

  // A streamed session from a folder of timestamped images (rigloc-client session --images):
  // the held-out images of one camera as a one-camera rig, a second apart, with the true motions
  // as VIO, replayed in real time (as fast as possible, the server would drop frames still
  // arriving while one is localized); every localization within 2 deg / 0.25 m, and fused
  // poses come back. Once tracking, the frames are matched under the session's predicted prior,
  // whose orientation is the predicted pose's (this scene's world is not z-up nor its
  // one-camera rig x-forward: a level prior at the predicted heading rejected frames 3 and 4).
  {
    const std::string folder = work + "/session_images";
    RigCalibration rig = VirtualRig(model, {queries.front()});
    rig.cameras.front().name = "cam0";
    fs::create_directories(folder + "/cam0");
    std::vector<VioMotion> vio;
    std::vector<StampedPose> truth;
    for (const ColmapImage* image : queries) {
      if (image->camera_id != queries.front()->camera_id) continue;
      const double t = 1.0 + truth.size();
      truth.push_back({t, image->cam_from_world.Inverse()});
      fs::copy_file(images + "/" + image->name,
                    folder + "/cam0/" + std::to_string(static_cast<int>(t)) + ".000" +
                        fs::path(image->name).extension().string());
      if (truth.size() > 1) {
        const Rigid3d& prev = truth[truth.size() - 2].world_from_rig;
        vio.push_back({t - 1, t, prev.Inverse() * truth.back().world_from_rig, 0.01, 0.002});
      }
    }
    ASSERT_GE(truth.size(), 3u);
    WriteRigCalibration(folder + "/rig.txt", rig);
    WriteVioMotions(folder + "/vio.txt", vio);
    std::string output;
    const int code = test::RunCommand(
        test::BinDir() + "/client/rigloc-client session --server " + server.address + " --images " +
            folder + " --rig " + folder + "/rig.txt --vio " + folder + "/vio.txt --speed 1 --out-dir " +
            folder + "/out",
        &output);
    EXPECT_EQ(code, 0) << output;
    EXPECT_NE(output.find(std::to_string(truth.size()) + " rig frames from"), std::string::npos) << output;
    const std::vector<StampedPose> localized = ReadTumFile(folder + "/out/localization.tum");
    // Every frame that got a result localized; under load the server may drop one still arriving
    // while the previous is localized (newest frame wins), never more here.
    std::ifstream frames_csv(folder + "/out/frames.csv");
    size_t results = 0;
    for (std::string line; std::getline(frames_csv, line);) results += line.find("LOCALIZATION_STATUS_") != std::string::npos;
    EXPECT_EQ(localized.size(), results) << output;
    EXPECT_GE(results + 1, truth.size()) << output;
    for (const StampedPose& pose : localized) {
      const Rigid3d& expected = truth.at(static_cast<size_t>(std::lround(pose.timestamp)) - 1).world_from_rig;
      EXPECT_LT((pose.world_from_rig.translation - expected.translation).norm(), 0.25) << pose.timestamp;
      EXPECT_LT(RotationAngle(pose.world_from_rig.rotation, expected.rotation), 2 * M_PI / 180) << pose.timestamp;
    }
    EXPECT_FALSE(ReadTumFile(folder + "/out/fused.tum").empty()) << output;
  }
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 30), 0) << ReadAll(server.log);
}

TEST(RealImagesTest, BadInputNamesTheProblem) {
  std::string output;
  const std::string rigloc = test::BinDir() + "/tools/rigloc/rigloc";
  const std::string dir = test::MakeTempDir("real_bad");
  // A model whose images are not in the folder.
  fs::create_directories(dir + "/model");
  std::ofstream(dir + "/model/cameras.txt") << "1 PINHOLE 100 100 50 50 50 50\n";
  std::ofstream(dir + "/model/images.txt") << "1 1 0 0 0 0 0 0 1 missing.jpg\n\n2 1 0 0 0 1 0 0 1 other.jpg\n\n";
  std::ofstream(dir + "/model/points3D.txt") << "";
  EXPECT_EQ(test::RunCommand(rigloc + " map colmap --model " + dir + "/model --images " + dir +
                                 " --work " + dir + "/work --out " + dir + "/map.rlm",
                             &output),
            2);
  EXPECT_NE(output.find("image missing.jpg not found"), std::string::npos) << output;
  EXPECT_EQ(test::RunCommand(rigloc + " map colmap --model " + dir + "/model --images " + dir +
                                 " --work " + dir + "/work --out " + dir + "/map.rlm --image-list " +
                                 dir + "/nope.txt",
                             &output),
            2);
  EXPECT_NE(output.find("nope.txt: cannot open"), std::string::npos) << output;
  // A missing COLMAP executable.
  ColmapCliOptions colmap;
  colmap.executable = "/nonexistent/colmap";
  test::ExpectInputError([&] { RunColmap(colmap, "help", {}, dir + "/log.txt"); },
                         {"cannot run '/nonexistent/colmap'"});
  colmap = ColmapCliOptions();
  colmap.max_image_size = 10;
  std::string error;
  EXPECT_FALSE(colmap.IsValid(&error));
  EXPECT_NE(error.find("max_image_size = 10"), std::string::npos);
  // Query frames with the wrong number of images for the rig.
  std::ofstream(dir + "/rig.txt") << "0 cam 1 0 0 0 0 0 0 PINHOLE 100 100 50 50 50 50\n";
  std::ofstream(dir + "/frames.txt") << "0 a.jpg b.jpg\n";
  EXPECT_EQ(test::RunCommand(rigloc + " query colmap --images " + dir + " --rig " + dir +
                                 "/rig.txt --frames " + dir + "/frames.txt --out " + dir + "/q",
                             &output),
            2);
  EXPECT_NE(output.find("frames.txt:1: 2 images for a rig of 1 cameras"), std::string::npos) << output;
  // Two frames at one timestamp; and a failed run leaves no traversal of an earlier one.
  fs::create_directories(dir + "/q");
  std::ofstream(dir + "/q/frames.bin") << "an earlier run's frames";
  std::ofstream(dir + "/frames.txt") << "0 a.jpg\n0.0001 b.jpg\n";
  EXPECT_EQ(test::RunCommand(rigloc + " query colmap --images " + dir + " --rig " + dir +
                                 "/rig.txt --frames " + dir + "/frames.txt --out " + dir + "/q",
                             &output),
            2);
  EXPECT_NE(output.find("frames.txt:2: timestamp 0.000100 repeats an earlier frame's"), std::string::npos) << output;
  EXPECT_FALSE(fs::exists(dir + "/q/frames.bin"));
  // An image of another size than its rig camera (COLMAP records the size it read).
  {
    ColmapDatabase database = ColmapDatabase::Create(dir + "/sizes.db");
    Camera camera;
    camera.model = CameraModelId::kPinhole;
    camera.width = 200;
    camera.height = 100;
    camera.params = {50, 50, 100, 50};
    const uint32_t image = database.WriteImage("a.jpg", database.WriteCamera(camera));
    FeatureSet features;
    features.keypoints = {1, 1};
    features.descriptors.assign(kDescriptorDim, 7);
    database.WriteFeatures(image, features);
  }
  const RigCalibration square = ReadRigCalibration(dir + "/rig.txt");  // 100 x 100
  test::ExpectInputError([&] { FramesFromDatabase(dir + "/sizes.db", {{0.0, {"a.jpg"}}}, &square); },
                         {"image 'a.jpg' is 200x100 but the rig's camera 0 ('cam') is 100x100"});
  EXPECT_EQ(FramesFromDatabase(dir + "/sizes.db", {{0.0, {"a.jpg"}}}).size(), 1u);  // unchecked
  // A database without the model's images.
  ColmapDatabase::Create(dir + "/empty.db");
  ColmapModel model = ReadColmapModel(dir + "/model");
  test::ExpectInputError([&] { WithDatabaseIds(model, dir + "/empty.db"); },
                         {"has no image named 'missing.jpg'"});
}

}  // namespace
}  // namespace rigloc

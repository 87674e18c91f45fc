#include "core/mapping/colmap_cli.h"

#include <spawn.h>
#include <spdlog/spdlog.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <chrono>
#include <filesystem>
#include <fcntl.h>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <thread>

#include "core/io/colmap_database.h"
#include "core/util/error.h"
#include "core/util/process.h"
#include "core/util/timer.h"

namespace rigloc {
namespace fs = std::filesystem;
namespace {

std::string CameraParams(const Camera& camera) {
  std::ostringstream out;
  out.precision(17);
  for (size_t k = 0; k < camera.params.size(); ++k) out << (k ? "," : "") << camera.params[k];
  return out.str();
}

bool SameCamera(const Camera& a, const Camera& b) {
  return a.model == b.model && a.width == b.width && a.height == b.height && a.params == b.params;
}

}  // namespace

bool ColmapCliOptions::IsValid(std::string* error) const {
  std::ostringstream message;
  if (executable.empty()) message << "executable is empty";
  else if (num_threads < 1) message << "num_threads = " << num_threads << ". Violated constraint: num_threads >= 1";
  else if (max_image_size < 100) message << "max_image_size = " << max_image_size << ". Violated constraint: max_image_size >= 100";
  else if (max_num_features < 100) message << "max_num_features = " << max_num_features << ". Violated constraint: max_num_features >= 100";
  else if (nearby_images < 1) message << "nearby_images = " << nearby_images << ". Violated constraint: nearby_images >= 1";
  else if (!(max_pair_angle_deg > 0 && max_pair_angle_deg <= 180)) message << "max_pair_angle_deg = " << max_pair_angle_deg << ". Violated constraint: 0 < max_pair_angle_deg <= 180";
  else return true;
  if (error) *error = message.str();
  return false;
}

double RunColmap(const ColmapCliOptions& options, const std::string& command,
                 const std::vector<std::string>& args, const std::string& log_path) {
  std::vector<std::string> argv = {options.executable, command};
  argv.insert(argv.end(), args.begin(), args.end());
  // COLMAP's glog would otherwise write log files into /tmp on every run: keep them in our log.
  if (command != "help") argv.insert(argv.end(), {"--log_to_stderr", "1"});
  double last_report = 0;
  ProcessResult result;
  try {
    // COLMAP's CLI links Qt; without a display it must not try to open one.
    result = RunProcess(argv, log_path, {"QT_QPA_PLATFORM=offscreen"}, [&](double elapsed) {
      if (elapsed - last_report < 5) return;
      last_report = elapsed;
      std::string last = LastLines(log_path, 1);
      if (!last.empty()) last = last.substr(std::min(last.size(), last.find_first_not_of("\n ")));
      if (last.size() > 100) last = last.substr(0, 100) + "...";
      spdlog::info("colmap {}: {:.0f} s{}", command, elapsed, last.empty() ? "" : ", log: " + last);
    });
  } catch (const InputError& error) {
    ThrowInputError(error.what(), " (is COLMAP installed? Debian package 'colmap')");
  }
  RIGLOC_CHECK_INPUT(result.ok(), "colmap ", command, " failed (exit ", result.exit_code, "); log ", log_path,
                     ":", LastLines(log_path, 8));
  spdlog::info("colmap {}: done in {:.1f} s", command, result.seconds);
  return result.seconds;
}

double ExtractFeatures(const ColmapCliOptions& options, const std::string& database_path,
                       const std::string& image_dir,
                       const std::vector<std::pair<std::string, Camera>>& images,
                       const std::string& work_dir) {
  std::string error;
  RIGLOC_CHECK_INPUT(options.IsValid(&error), "colmap options: ", error);
  fs::create_directories(work_dir);
  std::set<std::string> present;
  if (fs::exists(database_path))
    for (const DatabaseImage& image : ColmapDatabase::OpenReadOnly(database_path).ReadImages())
      present.insert(image.name);
  // One extractor run per distinct camera (COLMAP takes one set of intrinsics per run).
  std::vector<std::pair<Camera, std::vector<std::string>>> groups;
  for (const auto& image : images) {
    const std::string& name = image.first;
    const Camera& camera = image.second;
    RIGLOC_CHECK_INPUT(fs::exists(fs::path(image_dir) / name), "image ", name, " not found in ",
                       image_dir);
    if (present.count(name)) continue;
    auto it = std::find_if(groups.begin(), groups.end(),
                           [&](const auto& group) { return SameCamera(group.first, camera); });
    if (it == groups.end()) groups.push_back({camera, {}}), it = groups.end() - 1;
    it->second.push_back(name);
  }
  double seconds = 0;
  for (size_t g = 0; g < groups.size(); ++g) {
    const std::string list = work_dir + "/extract_" + std::to_string(g) + ".txt";
    {
      std::ofstream out(list);
      for (const auto& name : groups[g].second) out << name << "\n";
    }
    spdlog::info("extracting SIFT features of {} images (camera {} {})", groups[g].second.size(),
                 CameraModelName(groups[g].first.model), CameraParams(groups[g].first));
    // COLMAP downscales larger images for SIFT (keypoints are scaled back): said, not hidden.
    const Camera& camera = groups[g].first;
    if (std::max(camera.width, camera.height) > options.max_image_size)
      spdlog::warn("{}x{} images are downscaled to {} px on their longer side for SIFT "
                   "(--SiftExtraction.max_image_size; fewer, coarser features than at full size)",
                   camera.width, camera.height, options.max_image_size);
    seconds += RunColmap(
        options, "feature_extractor",
        {"--database_path", database_path, "--image_path", image_dir, "--image_list_path", list,
         "--ImageReader.camera_model", CameraModelName(groups[g].first.model),
         "--ImageReader.single_camera", "1", "--ImageReader.camera_params",
         CameraParams(groups[g].first), "--SiftExtraction.use_gpu", "0",
         "--SiftExtraction.num_threads", std::to_string(options.num_threads),
         "--SiftExtraction.max_image_size", std::to_string(options.max_image_size),
         "--SiftExtraction.max_num_features", std::to_string(options.max_num_features)},
        work_dir + "/extract_" + std::to_string(g) + ".log");
  }
  return seconds;
}

std::vector<std::pair<std::string, std::string>> NearbyPairs(const ColmapModel& model,
                                                             const ColmapCliOptions& options) {
  struct View {
    std::string name;
    Eigen::Vector3d center, axis;
  };
  std::vector<View> views;
  for (const auto& [id, image] : model.images) {
    const Rigid3d world_from_cam = image.cam_from_world.Inverse();
    views.push_back({image.name, world_from_cam.translation,
                     world_from_cam.rotation * Eigen::Vector3d::UnitZ()});
  }
  const double min_cos = std::cos(options.max_pair_angle_deg * M_PI / 180);
  std::set<std::pair<std::string, std::string>> pairs;
  for (size_t i = 0; i < views.size(); ++i) {
    std::vector<std::pair<double, size_t>> by_distance;
    for (size_t j = 0; j < views.size(); ++j)
      if (j != i && views[i].axis.dot(views[j].axis) >= min_cos)
        by_distance.push_back({(views[i].center - views[j].center).norm(), j});
    std::sort(by_distance.begin(), by_distance.end());
    for (size_t k = 0; k < by_distance.size() && k < static_cast<size_t>(options.nearby_images); ++k) {
      const std::string& a = views[i].name;
      const std::string& b = views[by_distance[k].second].name;
      pairs.insert(a < b ? std::make_pair(a, b) : std::make_pair(b, a));
    }
  }
  return {pairs.begin(), pairs.end()};
}

double MatchPairs(const ColmapCliOptions& options, const std::string& database_path,
                  const std::vector<std::pair<std::string, std::string>>& pairs,
                  const std::string& work_dir) {
  RIGLOC_CHECK_INPUT(!pairs.empty(), "no image pairs to match in ", database_path);
  const std::string list = work_dir + "/pairs.txt";
  {
    std::ofstream out(list);
    for (const auto& [a, b] : pairs) out << a << " " << b << "\n";
  }
  spdlog::info("matching {} image pairs", pairs.size());
  return RunColmap(options, "matches_importer",
                   {"--database_path", database_path, "--match_list_path", list, "--match_type",
                    "pairs", "--SiftMatching.use_gpu", "0", "--SiftMatching.num_threads",
                    std::to_string(options.num_threads)},
                   work_dir + "/matching.log");
}

ColmapModel WithDatabaseIds(const ColmapModel& model, const std::string& database_path) {
  std::map<std::string, DatabaseImage> by_name;
  for (const DatabaseImage& image : ColmapDatabase::OpenReadOnly(database_path).ReadImages())
    by_name[image.name] = image;
  ColmapModel out;
  for (const auto& [id, image] : model.images) {
    auto it = by_name.find(image.name);
    RIGLOC_CHECK_INPUT(it != by_name.end(), database_path, ": has no image named '", image.name,
                       "' (of the known-pose model)");
    ColmapImage renumbered = image;
    renumbered.image_id = it->second.image_id;
    renumbered.camera_id = it->second.camera_id;
    renumbered.points2D.clear();
    const auto camera = model.cameras.find(image.camera_id);
    RIGLOC_CHECK_INPUT(camera != model.cameras.end(), "known-pose model: image '", image.name,
                       "' names missing camera ", image.camera_id);
    auto [existing, inserted] = out.cameras.emplace(renumbered.camera_id, camera->second);
    RIGLOC_CHECK_INPUT(inserted || SameCamera(existing->second, camera->second), database_path,
                       ": database camera ", renumbered.camera_id,
                       " holds images of different known cameras");
    out.images[renumbered.image_id] = renumbered;
  }
  return out;
}

KnownPoseMapping MapWithKnownPoses(const ColmapCliOptions& options, const ColmapModel& model,
                                   const std::string& image_dir, const std::string& work_dir) {
  RIGLOC_CHECK_INPUT(model.images.size() >= 2, "known-pose model: needs at least 2 images, has ",
                     model.images.size());
  fs::create_directories(work_dir);
  KnownPoseMapping result;
  result.database_path = work_dir + "/database.db";
  std::vector<std::pair<std::string, Camera>> images;
  for (const auto& [id, image] : model.images) {
    const auto camera = model.cameras.find(image.camera_id);
    RIGLOC_CHECK_INPUT(camera != model.cameras.end(), "known-pose model: image '", image.name,
                       "' names missing camera ", image.camera_id);
    images.push_back({image.name, camera->second});
  }
  result.seconds_features = ExtractFeatures(options, result.database_path, image_dir, images, work_dir);
  result.seconds_matching =
      MatchPairs(options, result.database_path, NearbyPairs(model, options), work_dir);
  const std::string known_dir = work_dir + "/known";
  const std::string triangulated_dir = work_dir + "/triangulated";
  result.sparse_dir = work_dir + "/sparse";
  for (const auto& dir : {known_dir, triangulated_dir, result.sparse_dir}) {
    fs::remove_all(dir);
    fs::create_directories(dir);
  }
  WriteColmapModelText(WithDatabaseIds(model, result.database_path), known_dir);
  spdlog::info("triangulating with the known poses");
  result.seconds_triangulation = RunColmap(
      options, "point_triangulator",
      {"--database_path", result.database_path, "--image_path", image_dir, "--input_path",
       known_dir, "--output_path", triangulated_dir, "--Mapper.num_threads",
       std::to_string(options.num_threads), "--Mapper.ba_refine_focal_length", "0",
       "--Mapper.ba_refine_principal_point", "0", "--Mapper.ba_refine_extra_params", "0"},
      work_dir + "/triangulation.log");
  spdlog::info("bundle adjustment of the points, poses and intrinsics held");
  result.seconds_triangulation += RunColmap(
      options, "bundle_adjuster",
      {"--input_path", triangulated_dir, "--output_path", result.sparse_dir,
       "--BundleAdjustment.refine_extrinsics", "0", "--BundleAdjustment.refine_focal_length", "0",
       "--BundleAdjustment.refine_principal_point", "0", "--BundleAdjustment.refine_extra_params",
       "0"},
      work_dir + "/bundle_adjustment.log");
  result.num_points = ReadColmapModel(result.sparse_dir).points3D.size();
  RIGLOC_CHECK_INPUT(result.num_points > 0, "COLMAP triangulated no points in ", result.sparse_dir,
                     " (see ", work_dir, "/triangulation.log)");
  return result;
}

PoseAgreement MeasurePoseAgreement(const ColmapCliOptions& options, const std::string& sparse_dir,
                                   const ColmapModel& known, const std::string& work_dir,
                                   double* seconds) {
  const std::string free_dir = work_dir + "/free";
  fs::remove_all(free_dir);
  fs::create_directories(free_dir);
  spdlog::info("bundle adjustment with the poses free (how well the known poses agree with the images)");
  const double spent = RunColmap(
      options, "bundle_adjuster",
      {"--input_path", sparse_dir, "--output_path", free_dir, "--BundleAdjustment.refine_extrinsics", "1",
       "--BundleAdjustment.refine_focal_length", "0", "--BundleAdjustment.refine_principal_point", "0",
       "--BundleAdjustment.refine_extra_params", "0", "--BundleAdjustment.max_num_iterations", "200"},
      work_dir + "/free_adjustment.log");
  if (seconds) *seconds = spent;
  return ComparePoses(known, ReadColmapModel(free_dir), "known poses against " + free_dir);
}

std::vector<RigFrame> FramesFromDatabase(
    const std::string& database_path,
    const std::vector<std::pair<double, std::vector<std::string>>>& frames,
    const RigCalibration* rig) {
  const ColmapDatabase database = ColmapDatabase::OpenReadOnly(database_path);
  std::map<std::string, DatabaseImage> by_name;
  for (const DatabaseImage& image : database.ReadImages()) by_name[image.name] = image;
  std::vector<RigFrame> out;
  out.reserve(frames.size());
  for (const auto& [timestamp, names] : frames) {
    RigFrame& frame = out.emplace_back();
    frame.timestamp = timestamp;
    for (size_t c = 0; c < names.size(); ++c) {
      auto it = by_name.find(names[c]);
      RIGLOC_CHECK_INPUT(it != by_name.end(), database_path, ": has no image named '", names[c], "'");
      if (rig) {
        // The rig's intrinsics are for images of its size: another size means another camera
        // or a resized image, and every ray would be wrong.
        const auto [width, height] = database.ReadCameraSize(it->second.camera_id);
        const Camera& camera = rig->cameras[c].camera;
        RIGLOC_CHECK_INPUT(width == camera.width && height == camera.height, "image '", names[c],
                           "' is ", width, "x", height, " but the rig's camera ", c, " ('",
                           rig->cameras[c].name, "') is ", camera.width, "x", camera.height);
      }
      frame.cameras.push_back(database.ReadFeatures(it->second.image_id));
    }
  }
  return out;
}

RigCalibration VirtualRig(const ColmapModel& model, const std::vector<const ColmapImage*>& images) {
  RIGLOC_ASSERT(!images.empty());
  RigCalibration rig;
  const Rigid3d world_from_rig = images.front()->cam_from_world.Inverse();
  for (const ColmapImage* image : images)
    rig.cameras.push_back({image->name, model.cameras.at(image->camera_id),
                           image->cam_from_world * world_from_rig});
  return rig;
}

}  // namespace rigloc

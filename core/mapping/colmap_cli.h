// Mapping with known poses through Debian's COLMAP 3.8 command-line tools (Geppert et al. 2019,
// "Map creation": a COLMAP reconstruction triangulated from GPS/INS poses):
//   feature_extractor (CPU SIFT, the given intrinsics) -> matches_importer on pairs of nearby
//   images (chosen from the known poses) -> point_triangulator with the known poses ->
//   bundle_adjuster with poses and intrinsics held -> rigloc's map builder.
// COLMAP numbers images in its own order: the known model is rewritten with the database's
// image and camera ids (by image name) before triangulation.
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "core/io/colmap_model.h"
#include "core/io/query_format.h"
#include "core/mapping/pose_agreement.h"

namespace rigloc {

struct ColmapCliOptions {
  std::string executable = "colmap";
  int num_threads = 2;
  int max_image_size = 1600;    // SiftExtraction.max_image_size
  int max_num_features = 8192;  // SiftExtraction.max_num_features
  int nearby_images = 5;        // matched with each image (by camera-centre distance)
  double max_pair_angle_deg = 70;  // between the optical axes of a pair

  bool IsValid(std::string* error) const;
};

// Runs `colmap COMMAND ARGS...`; its output goes to `log_path`. Long steps report their progress
// (the last line of COLMAP's log) every few seconds. Returns the wall time in seconds. Throws
// InputError when the executable is missing or COLMAP fails (with the end of its log).
double RunColmap(const ColmapCliOptions& options, const std::string& command,
                 const std::vector<std::string>& args, const std::string& log_path);

// Extracts SIFT features of the named images (relative to `image_dir`) into `database_path`
// (created if missing), with each image's camera intrinsics (one run per distinct camera).
// Images already in the database are skipped. Returns the seconds spent.
double ExtractFeatures(const ColmapCliOptions& options, const std::string& database_path,
                       const std::string& image_dir,
                       const std::vector<std::pair<std::string, Camera>>& images,
                       const std::string& work_dir);

// Pairs of image names to match: each image with its `nearby_images` nearest images by camera
// centre whose optical axes differ by at most `max_pair_angle_deg`.
std::vector<std::pair<std::string, std::string>> NearbyPairs(const ColmapModel& model,
                                                             const ColmapCliOptions& options);

// Matches the given pairs (matches_importer, exhaustive SIFT matching within each pair, with
// geometric verification). Returns the seconds spent.
double MatchPairs(const ColmapCliOptions& options, const std::string& database_path,
                  const std::vector<std::pair<std::string, std::string>>& pairs,
                  const std::string& work_dir);

// The model with the database's image and camera ids (matched by image name), without points.
// Throws InputError naming an image of the model that the database lacks.
ColmapModel WithDatabaseIds(const ColmapModel& model, const std::string& database_path);

struct KnownPoseMapping {
  std::string sparse_dir;  // the triangulated, bundle-adjusted model (binary)
  std::string database_path;
  double seconds_features = 0, seconds_matching = 0, seconds_triangulation = 0;
  size_t num_points = 0;
};

// The whole COLMAP part of the mapping for `model` (known poses, any points ignored) over the
// images in `image_dir`, in `work_dir`: database.db, known/, triangulated/, sparse/.
KnownPoseMapping MapWithKnownPoses(const ColmapCliOptions& options, const ColmapModel& model,
                                   const std::string& image_dir, const std::string& work_dir);

// How well the known poses agree with the images (core/mapping/pose_agreement.h): a bundle
// adjustment of `sparse_dir` (MapWithKnownPoses' model) with the poses free and the intrinsics
// held, into work_dir/free/, compared with `known`. Seconds of the adjustment in `seconds`.
PoseAgreement MeasurePoseAgreement(const ColmapCliOptions& options, const std::string& sparse_dir,
                                   const ColmapModel& known, const std::string& work_dir,
                                   double* seconds = nullptr);

// Rig frames from a COLMAP database, read in one pass: frame k has timestamp frames[k].first and
// for rig camera c the features of image frames[k].second[c]. Throws InputError naming a missing
// image, or (with `rig`) an image whose size is not its rig camera's.
std::vector<RigFrame> FramesFromDatabase(
    const std::string& database_path,
    const std::vector<std::pair<double, std::vector<std::string>>>& frames,
    const RigCalibration* rig = nullptr);

// A virtual rig of posed model images (e.g. consecutive photos of a static scene): the rig frame
// is the first image's camera frame, cam_from_rig from the images' poses, cameras named by image.
RigCalibration VirtualRig(const ColmapModel& model, const std::vector<const ColmapImage*>& images);

}  // namespace rigloc

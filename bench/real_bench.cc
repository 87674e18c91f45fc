// rigloc-real-bench: real images (docs/BENCHMARKS.md). For each Strecha scene: map the even images
// with COLMAP and the known poses (rigloc map colmap's pipeline), localize the odd images one by
// one and as virtual rigs of 2 and 3 consecutive odd images (cam_from_rig from the ground truth),
// and, in the same run, register the same single images with COLMAP's image_registrator against
// the same model after matching each of them to every map image. Prints the RobotCar classes,
// median errors (rotation; position in 3D: the scenes have no ground plane) and the time per
// query: rigloc from the start of matching to the pose; COLMAP matching + registration (feature
// extraction excluded for both).
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <map>
#include <sstream>

#include "core/util/allocator.h"
#include "bench/json_rows.h"
#include "core/eval/calibration.h"
#include "core/eval/evaluation.h"
#include "core/eval/rig_perturbation.h"
#include "core/features/sift.h"
#include "core/util/timer.h"
#include "core/io/colmap_database.h"
#include "core/localizer/localizer.h"
#include "core/map/map_builder.h"
#include "core/mapping/colmap_cli.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/logging.h"

namespace rigloc {
namespace {
namespace fs = std::filesystem;

struct Errors {
  std::string scene, method;
  size_t rig_size = 1;  // images per query
  size_t queries = 0;
  std::vector<double> rotation_deg, position_m, time_ms;  // per localized query
  // Per localized rig query: the fewest inliers any of its cameras had; and the queries whose
  // result named a calibration suspect (docs/ARCHITECTURE.md, pipeline step 6).
  std::vector<double> min_camera_inliers;
  size_t suspected = 0;
  // LOCALIZED queries returned unrefined because the guided verification failed (+g only).
  size_t unrefined = 0;
  // Rigs: per LOCALIZED rig query, its position error over the median of its cameras' errors
  // when each is localized alone by the same localizer (issue 23's target: at most 1).
  std::vector<double> rig_over_cameras;
  size_t rig_not_worse = 0;
  // Pose uncertainty (issue 22): true errors within the stated 68 % bounds, and the NEES.
  std::vector<CalibrationSample> calibration;
  // The same, against a ground truth as accurate as the scene's own images show it to be: the
  // reference's error (the map images' known poses against a free bundle adjustment,
  // core/mapping/pose_agreement.h) added to the stated covariance.
  std::vector<CalibrationSample> calibration_with_reference;
  PoseAgreement reference;
  // Where the time goes (issue 20), per localized query: the stages of LocalizationStats.
  std::vector<double> rays_ms, words_ms, matching_ms, ransac_ms, refine_ms, check_ms;
  std::vector<double> features, matches, iterations;
  size_t retries = 0;  // exhaustive retries after a failed guided verification
};

void AddStages(Errors* errors, const LocalizationStats& stats) {
  errors->rays_ms.push_back(stats.time_rays_ms);
  errors->words_ms.push_back(stats.time_words_ms);
  errors->matching_ms.push_back(stats.time_matching_ms);
  errors->ransac_ms.push_back(stats.time_ransac_ms);
  errors->refine_ms.push_back(stats.time_refine_ms);
  errors->check_ms.push_back(stats.time_check_ms);
  errors->features.push_back(static_cast<double>(stats.num_features));
  errors->matches.push_back(static_cast<double>(stats.num_matches));
  errors->iterations.push_back(stats.ransac_iterations);
  errors->retries += stats.exhaustive_retry;
}

double MedianOf(const std::vector<double>& values) {
  return values.empty() ? NAN : Percentile(values, 0.5);
}

void Add(Errors* errors, const Rigid3d& world_from_estimate, const Rigid3d& world_from_truth,
         double time_ms) {
  errors->rotation_deg.push_back(
      RotationAngle(world_from_estimate.rotation, world_from_truth.rotation) * 180 / M_PI);
  errors->position_m.push_back((world_from_estimate.translation - world_from_truth.translation).norm());
  errors->time_ms.push_back(time_ms);
}

double Within(const Errors& errors, double degrees, double metres) {
  size_t count = 0;
  for (size_t k = 0; k < errors.rotation_deg.size(); ++k)
    count += errors.rotation_deg[k] <= degrees && errors.position_m[k] <= metres;
  return errors.queries ? 100.0 * count / errors.queries : 0;
}

// Wrong calibrations (--perturb): per scene, rig size, localizer and perturbation of the rig's
// last camera, over every combination of the query images.
struct PerturbedRow {
  std::string scene, method, perturbation;
  size_t queries = 0, localized = 0, suspected = 0, named = 0;
  size_t wrong = 0;  // LOCALIZED more than 0.25 m (3D) or 2 deg off
  double max_error_m = 0;  // of a LOCALIZED query
  std::vector<double> position_m;
};

// Windows of the query images (--patches): per scene, window size, mode and ambiguity check,
// each query's features within a square window of the image localized alone, as if the
// frame's first matches lay on one patch (the ambiguity the check is for).
struct PatchRow {
  std::string scene, mode;
  int window = 0;
  bool check = false;
  size_t windows = 0, right = 0, wrong = 0, far = 0, ambiguous = 0, ambiguous_right = 0, other = 0;
};

// Every k-subset of {0..n-1}, in lexicographic order.
std::vector<std::vector<size_t>> Combinations(size_t n, size_t k) {
  std::vector<std::vector<size_t>> all;
  std::vector<size_t> pick(k);
  for (size_t i = 0; i < k; ++i) pick[i] = i;
  while (k <= n) {
    all.push_back(pick);
    size_t i = k;
    while (i > 0 && pick[i - 1] == n - k + i - 1) --i;
    if (i == 0) break;
    ++pick[i - 1];
    for (size_t j = i; j < k; ++j) pick[j] = pick[j - 1] + 1;
  }
  return all;
}

std::vector<const ColmapImage*> SortedImages(const ColmapModel& model) {
  std::vector<const ColmapImage*> images;
  for (const auto& [id, image] : model.images) images.push_back(&image);
  std::sort(images.begin(), images.end(), [](auto* a, auto* b) { return a->name < b->name; });
  return images;
}

std::vector<Errors> RunScene(const std::string& scene_dir, const std::string& work,
                             const ColmapCliOptions& colmap, const MapBuilderOptions& builder,
                             bool run_colmap, bool run_opencv, std::vector<PerturbedRow>* perturbed,
                             std::vector<double>* opencv_ms, bool adapt_refinement_threshold,
                             bool ambiguity_check, std::vector<PatchRow>* patches) {
  const std::string scene = fs::path(scene_dir).filename().string();
  const ColmapModel model = ReadColmapModel(scene_dir);
  const std::string image_dir = scene_dir + "/images";
  const auto images = SortedImages(model);
  ColmapModel map_model;
  map_model.cameras = model.cameras;
  std::vector<const ColmapImage*> queries;
  for (size_t k = 0; k < images.size(); ++k) {
    if (k % 2 == 0) map_model.images[images[k]->image_id] = *images[k];
    else queries.push_back(images[k]);
  }
  spdlog::info("{}: mapping {} images, {} queries", scene, map_model.images.size(), queries.size());
  const KnownPoseMapping mapping = MapWithKnownPoses(colmap, map_model, image_dir, work + "/map");
  const Map map = BuildMap(mapping.sparse_dir, mapping.database_path, builder);
  const PoseAgreement reference = MeasurePoseAgreement(colmap, mapping.sparse_dir, map_model, work + "/map");
  spdlog::info("{}: the ground truth against a free bundle adjustment of the map images: {:.2f} mm, "
               "{:.4f} deg per axis", scene, 1e3 * reference.sigma_position_m,
               reference.sigma_rotation_rad * 180 / M_PI);
  Matrix6d reference_covariance = Matrix6d::Zero();
  reference_covariance.topLeftCorner<3, 3>().diagonal().setConstant(std::pow(reference.sigma_rotation_rad, 2));
  reference_covariance.bottomRightCorner<3, 3>().diagonal().setConstant(std::pow(reference.sigma_position_m, 2));
  LocalizerOptions plain_options;
  plain_options.adapt_refinement_threshold = adapt_refinement_threshold;
  if (!ambiguity_check) {
    plain_options.ambiguity.samples = 0;
    plain_options.iterative_ransac.ambiguity.samples = 0;
  }
  LocalizerOptions guided_options = plain_options;
  guided_options.guided_refinement = true;
  const Localizer plain(map, plain_options);
  const Localizer guided(map, guided_options);
  plain.WarmUp();  // the first query's time is then a warm one's
  guided.WarmUp();

  // Query features from the same extractor.
  const std::string query_db = work + "/query.db";
  std::vector<std::pair<std::string, Camera>> query_images;
  for (const ColmapImage* image : queries)
    query_images.push_back({image->name, model.cameras.at(image->camera_id)});
  ExtractFeatures(colmap, query_db, image_dir, query_images, work + "/query");

  std::vector<Errors> results;
  // Each query image's position error alone, per localizer (for the rigs' comparison).
  std::map<const Localizer*, std::map<std::string, double>> single_error;
  // Single images and virtual rigs of 2 and 3 consecutive query images.
  // The same queries with features from OpenCV's SIFT (core/features/sift.h, what
  // rigloc-client localize --images sends) instead of COLMAP's extractor.
  std::map<std::string, FeatureSet> opencv_features;
  if (run_opencv)
    for (const ColmapImage* image : queries) {
      const cv::Mat gray = ReadGrayImage(image_dir + "/" + image->name);
      const Timer timer;
      opencv_features[image->name] = ExtractSift(gray, SiftOptions(), image->name);
      opencv_ms->push_back(timer.ElapsedMs());
    }
  for (const bool opencv : {false, true})
  for (const Localizer* localizer : {&plain, &guided})
  for (size_t rig_size : {1, 2, 3}) {
    if (opencv && !run_opencv) continue;
    Errors errors;
    errors.scene = scene;
    errors.rig_size = rig_size;
    errors.reference = reference;
    errors.method = std::string(opencv ? "opencv " : "rigloc ") +
                    (rig_size == 1 ? "single" : "rig of " + std::to_string(rig_size)) +
                    (localizer == &guided ? " +g" : "");
    for (size_t first = 0; first + rig_size <= queries.size(); ++first) {
      const std::vector<const ColmapImage*> images(queries.begin() + first,
                                                   queries.begin() + first + rig_size);
      const RigCalibration rig = VirtualRig(model, images);
      const Rigid3d world_from_rig = images.front()->cam_from_world.Inverse();  // ground truth
      std::vector<std::string> names;
      for (const ColmapImage* image : images) names.push_back(image->name);
      RigFrame frame = FramesFromDatabase(query_db, {{static_cast<double>(first), names}}).front();
      if (opencv)
        for (size_t k = 0; k < names.size(); ++k) frame.cameras[k] = opencv_features.at(names[k]);
      ++errors.queries;
      const LocalizationResult result = localizer->Localize(rig, frame);
      errors.suspected += !result.calibration_suspects.empty();
      errors.unrefined += result.success() && result.stats.pose_refinement ==
                                                  LocalizationStats::PoseRefinement::kPlainVerificationFailed;
      if (result.success()) {
        Add(&errors, result.world_from_rig(), world_from_rig, result.stats.time_total_ms);
        AddStages(&errors, result.stats);
        errors.min_camera_inliers.push_back(static_cast<double>(
            *std::min_element(result.inliers_per_camera.begin(), result.inliers_per_camera.end())));
        if (result.uncertainty.valid) {
          errors.calibration.push_back(SampleCalibration(result.uncertainty, result.world_from_rig(), world_from_rig));
          // Isotropic, so the same in the rig frame as in any other.
          const PoseUncertainty widened = UncertaintyFromCovariance(
              result.uncertainty.covariance + reference_covariance, result.world_from_rig());
          errors.calibration_with_reference.push_back(
              SampleCalibration(widened, result.world_from_rig(), world_from_rig));
        }
        const double error = errors.position_m.back();
        const std::string key = opencv ? "opencv " : "";
        if (rig_size == 1) single_error[localizer][key + names[0]] = error;
        std::vector<double> cameras;
        for (const std::string& name : names)
          if (single_error[localizer].count(key + name)) cameras.push_back(single_error[localizer][key + name]);
        if (rig_size > 1 && !cameras.empty()) {
          const double median = Percentile(cameras, 0.5);
          errors.rig_over_cameras.push_back(error / std::max(median, 1e-9));
          errors.rig_not_worse += error <= median;
        }
      }
    }
    results.push_back(errors);
  }
  if (perturbed) {
    for (const Localizer* localizer : {&plain, &guided})
      for (size_t rig_size : {2, 3}) {
        const auto combinations = Combinations(queries.size(), rig_size);
        for (const RigPerturbation& perturbation : StandardRigPerturbations()) {
          PerturbedRow row;
          row.scene = scene;
          row.method = "rig of " + std::to_string(rig_size) + (localizer == &guided ? " +g" : "");
          row.perturbation = perturbation.Name();
          for (const auto& picked : combinations) {
            std::vector<const ColmapImage*> images;
            std::vector<std::string> names;
            for (size_t k : picked) {
              images.push_back(queries[k]);
              names.push_back(queries[k]->name);
            }
            const uint32_t wrong = static_cast<uint32_t>(rig_size - 1);
            const RigCalibration rig = Perturb(VirtualRig(model, images), perturbation, wrong);
            const Rigid3d world_from_rig = images.front()->cam_from_world.Inverse();
            const RigFrame frame = FramesFromDatabase(query_db, {{0.0, names}}).front();
            const LocalizationResult result = localizer->Localize(rig, frame);
            ++row.queries;
            row.suspected += !result.calibration_suspects.empty();
            for (uint32_t c : result.calibration_suspects)
              row.named += IsPerturbed(rig, perturbation, wrong, c);
            if (!result.success()) continue;
            ++row.localized;
            const double error = (result.world_from_rig().translation - world_from_rig.translation).norm();
            const double angle = RotationAngle(result.world_from_rig().rotation, world_from_rig.rotation);
            row.position_m.push_back(error);
            row.max_error_m = std::max(row.max_error_m, error);
            row.wrong += error > 0.25 || angle > 2 * M_PI / 180;
          }
          spdlog::info("{} {} {}: {} of {} localized, {} more than 0.25 m / 2 deg off", scene,
                       row.method, row.perturbation, row.localized, row.queries, row.wrong);
          perturbed->push_back(row);
        }
      }
  }
  if (patches) {
    LocalizerOptions without = plain_options;
    without.ambiguity.samples = 0;
    without.iterative_ransac.ambiguity.samples = 0;
    LocalizerOptions with = plain_options;
    with.ambiguity = AmbiguityOptions();
    with.iterative_ransac.ambiguity = AmbiguityOptions();
    const Localizer unchecked(map, without), checked(map, with);
    std::map<const ColmapImage*, FeatureSet> features;  // each query's, read once
    for (const ColmapImage* query : queries)
      features[query] = FramesFromDatabase(query_db, {{0.0, {query->name}}}).front().cameras.front();
    for (const int window : {150, 200, 300})
      for (const LocalizationMode mode : {LocalizationMode::kExhaustive, LocalizationMode::kRig})
        for (const bool check : {false, true}) {
          PatchRow row;
          row.scene = scene;
          row.mode = ModeName(mode);
          row.window = window;
          row.check = check;
          for (const ColmapImage* query : queries) {
            const RigCalibration rig = VirtualRig(model, {query});
            const Rigid3d truth = query->cam_from_world.Inverse();
            const Camera& camera = model.cameras.at(query->camera_id);
            const FeatureSet& all = features.at(query);
            for (int x0 = 0; x0 + window <= static_cast<int>(camera.width); x0 += window / 2)
              for (int y0 = 0; y0 + window <= static_cast<int>(camera.height); y0 += window / 2) {
                RigFrame frame;
                frame.cameras.resize(1);
                FeatureSet& inside = frame.cameras.front();
                for (size_t i = 0; i < all.size(); ++i) {
                  const float x = all.keypoints[2 * i], y = all.keypoints[2 * i + 1];
                  if (x < x0 || x >= x0 + window || y < y0 || y >= y0 + window) continue;
                  inside.keypoints.insert(inside.keypoints.end(), {x, y});
                  inside.descriptors.insert(inside.descriptors.end(), all.descriptors.begin() + kDescriptorDim * i,
                                            all.descriptors.begin() + kDescriptorDim * (i + 1));
                }
                if (inside.size() < 40) continue;
                ++row.windows;
                const LocalizationResult result = (check ? checked : unchecked).Localize(rig, frame, mode);
                const double error = (result.world_from_rig().translation - truth.translation).norm();
                const double angle = RotationAngle(result.world_from_rig().rotation, truth.rotation);
                const bool off = error > 0.25 || angle > 2 * M_PI / 180;
                if (result.success()) {
                  ++(off ? row.wrong : row.right);
                  row.far += error > 1 || angle > 5 * M_PI / 180;
                } else if (result.reason.rfind("ambiguous", 0) == 0) {
                  ++row.ambiguous;
                  row.ambiguous_right += !off;
                } else {
                  ++row.other;
                }
              }
          }
          spdlog::info("{} windows of {} px, {}, ambiguity check {}: {} of {} LOCALIZED right, {} wrong, "
                       "{} rejected as ambiguous", scene, window, row.mode, check ? "on" : "off",
                       row.right, row.windows, row.wrong, row.ambiguous);
          patches->push_back(row);
        }
  }
  if (!run_colmap) return results;

  // COLMAP: the same single images, matched to every map image, then image_registrator.
  const std::string colmap_work = work + "/colmap_registration";
  fs::remove_all(colmap_work);
  fs::create_directories(colmap_work);
  const std::string database = colmap_work + "/database.db";
  fs::copy_file(mapping.database_path, database);
  ExtractFeatures(colmap, database, image_dir, query_images, colmap_work);
  std::vector<std::pair<std::string, std::string>> pairs;
  for (const ColmapImage* query : queries)
    for (const auto& [id, image] : map_model.images) pairs.push_back({query->name, image.name});
  const double seconds_matching = MatchPairs(colmap, database, pairs, colmap_work);
  const std::string registered = colmap_work + "/registered";
  fs::create_directories(registered);
  const double seconds_registration = RunColmap(
      colmap, "image_registrator",
      {"--database_path", database, "--input_path", mapping.sparse_dir, "--output_path", registered,
       "--Mapper.ba_refine_focal_length", "0", "--Mapper.ba_refine_principal_point", "0",
       "--Mapper.ba_refine_extra_params", "0"},
      colmap_work + "/registration.log");
  const ColmapModel registered_model = ReadColmapModel(registered);
  Errors errors;
  errors.scene = scene;
  errors.method = "COLMAP registrator";
  const double per_query_ms = 1000 * (seconds_matching + seconds_registration) / queries.size();
  for (const ColmapImage* query : queries) {
    ++errors.queries;
    for (const auto& [id, image] : registered_model.images)
      if (image.name == query->name)
        Add(&errors, image.cam_from_world.Inverse(), query->cam_from_world.Inverse(), per_query_ms);
  }
  results.push_back(errors);
  return results;
}

int Run(int argc, char** argv) {
  Flags flags(
      "rigloc-real-bench [--data DIR] [--scenes a,b] [--work-dir DIR] [--colmap=false] [--perturb]\n"
      "Maps and localizes the Strecha scenes; COLMAP's registration side by side.");
  flags.AddString("data", "../shared/data/strecha", "folder of the scenes");
  flags.AddString("scenes", "fountain-P11,Herz-Jesus-P8,entry-P10", "comma-separated scenes");
  flags.AddString("work-dir", "out/real", "work folder");
  flags.AddBool("colmap", true, "also register the queries with COLMAP");
  flags.AddInt("words", 0,
                "vocabulary size of the maps; 0: sized to each map as rigloc map does (a word per 8 points)");
  flags.AddString("json", "", "also write every printed row to this file as JSON (docs/BENCHMARKS.md)");
  flags.AddBool("opencv", true,
                "also localize the queries with features from OpenCV's SIFT (rigloc-client "
                "localize --images) instead of COLMAP's extractor (the opencv rows)");
  flags.AddBool("keep-freed-memory", true,
                "fix malloc's thresholds so freed frame buffers are reused (core/util/allocator.h); "
                "false: glibc's defaults, for an A/B");
  flags.AddBool("adapt-refinement-threshold", true,
                "the last refinement and the covariance take the inliers within three measured sigmas "
                "when that is wider than the threshold (LocalizerOptions::adapt_refinement_threshold)");
  flags.AddBool("ambiguity-check", true,
                "reject a pose that a distinct pose fits as well, and put off early acceptance of one "
                "in rig mode (LocalizerOptions::ambiguity)");
  flags.AddBool("patches", false,
                "also localize each query's features within square windows of 150, 200 and 300 px "
                "alone (stride half a window; at least 40 features), with and without the "
                "ambiguity check, and print that table");
  flags.AddBool("perturb", false,
                "also localize every 2- and 3-image rig with its last camera's calibration made "
                "wrong (shifted 0.1/0.5/2 m, rotated 1/5 deg, swapped) and print that table");
  if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
    std::cout << flags.Help();
    return 0;
  }
  // Before COLMAP or any localizer thread runs.
  if (flags.GetBool("keep-freed-memory") && !KeepFreedMemoryForReuse())
    spdlog::warn("could not set malloc's thresholds; glibc's defaults stay");
  ColmapCliOptions colmap;
  MapBuilderOptions builder;
  builder.num_words = static_cast<int>(flags.GetInt("words"));
  std::vector<Errors> all;
  std::vector<PerturbedRow> perturbed;
  std::vector<PatchRow> patches;
  std::vector<double> opencv_ms;
  std::stringstream scenes(flags.GetString("scenes"));
  std::string scene;
  while (std::getline(scenes, scene, ',')) {
    const std::string dir = flags.GetString("data") + "/" + scene;
    RIGLOC_CHECK_INPUT(fs::exists(dir + "/images.txt"), dir, ": not a scene (no images.txt)");
    for (auto& errors : RunScene(dir, flags.GetString("work-dir") + "/" + scene, colmap, builder,
                                 flags.GetBool("colmap"), flags.GetBool("opencv"),
                                 flags.GetBool("perturb") ? &perturbed : nullptr, &opencv_ms,
                                 flags.GetBool("adapt-refinement-threshold"),
                                 flags.GetBool("ambiguity-check"),
                                 flags.GetBool("patches") ? &patches : nullptr))
      all.push_back(std::move(errors));
  }
  std::printf("\n%-14s %-19s %7s %8s %8s %8s %9s %10s %10s %8s %8s %9s %8s %9s\n", "scene", "method", "queries",
              "2/.25", "5/.5", "10/5", "med_rot", "med_pos_3d", "ms/query", "cam_inl", "suspect",
              "unrefined", "vs_cams", "not_worse");
  JsonRows json;
  for (const Errors& e : all) {
    json.Row("real");
    json.Add("scene", e.scene);
    json.Add("method", e.method);
    json.Add("queries", e.queries);
    json.Add("within_2deg_0.25m_pct", Within(e, 2, 0.25));
    json.Add("within_5deg_0.5m_pct", Within(e, 5, 0.5));
    json.Add("within_10deg_5m_pct", Within(e, 10, 5));
    json.Add("med_rot_deg", e.rotation_deg.empty() ? NAN : Percentile(e.rotation_deg, 0.5));
    json.Add("med_pos_3d_m", e.position_m.empty() ? NAN : Percentile(e.position_m, 0.5));
    json.Add("ms_per_query", e.time_ms.empty() ? NAN : Percentile(e.time_ms, 0.5));
    json.Add("cam_inl", e.min_camera_inliers.empty() ? NAN : Percentile(e.min_camera_inliers, 0.5));
    json.Add("suspect", e.suspected);
    json.Add("unrefined", e.unrefined);
    json.Add("vs_cams", e.rig_over_cameras.empty() ? NAN : Percentile(e.rig_over_cameras, 0.5));
    json.Add("not_worse", e.rig_not_worse);
  }
  for (const Errors& e : all)
    std::printf("%-14s %-19s %7zu %7.1f%% %7.1f%% %7.1f%% %8.3fd %9.4fm %10.1f %8.0f %8zu %9zu %7.2fx %5zu/%-3zu\n", e.scene.c_str(),
                e.method.c_str(), e.queries, Within(e, 2, 0.25), Within(e, 5, 0.5),
                Within(e, 10, 5), e.rotation_deg.empty() ? NAN : Percentile(e.rotation_deg, 0.5),
                e.position_m.empty() ? NAN : Percentile(e.position_m, 0.5),
                e.time_ms.empty() ? NAN : Percentile(e.time_ms, 0.5),
                e.min_camera_inliers.empty() ? NAN : Percentile(e.min_camera_inliers, 0.5), e.suspected,
                e.unrefined, e.rig_over_cameras.empty() ? NAN : Percentile(e.rig_over_cameras, 0.5),
                e.rig_not_worse, e.rig_over_cameras.size());
  std::printf("\nratios against COLMAP, same run: median position error, time per query (for a rig:\n"
              "COLMAP's time per image times the rig's images)\n");
  for (const Errors& c : all) {
    if (c.method != "COLMAP registrator") continue;
    for (const Errors& r : all)
      if (r.scene == c.scene && r.method.rfind("rigloc", 0) == 0 && !r.time_ms.empty() &&
          !c.time_ms.empty())
        // COLMAP registers a rig's images one by one: rig_size registrations per rig query.
        std::printf("  %-14s %-19s position error rigloc/COLMAP %6.2fx, time COLMAP/rigloc %5.0fx\n",
                    c.scene.c_str(), r.method.c_str(),
                    Percentile(r.position_m, 0.5) / Percentile(c.position_m, 0.5),
                    r.rig_size * Percentile(c.time_ms, 0.5) / Percentile(r.time_ms, 0.5));
  }
  std::printf("cam_inl: median over localized queries of the fewest inliers of any camera; suspect: "
              "queries naming a calibration suspect; unrefined: +g queries returned as the plain "
              "pose because the guided verification failed\nvs_cams: median over rig queries of the "
              "rig's position error over the median of its images' errors alone (same localizer); "
              "not_worse: rig queries with a ratio <= 1\n");
  std::printf("+g: with guided refinement; position errors in 3D; rigloc time: start of matching to the pose; COLMAP time: "
              "matching to every map image + image_registrator, per query; extraction excluded\n");
  std::printf("\nstages (issue 20), medians over LOCALIZED queries, ms: rays, word assignment, "
              "matching, RANSAC, refinement (guided included), calibration check; features of the "
              "query, matches, RANSAC iterations, exhaustive retries\n%-14s %-19s %8s %7s %7s %7s "
              "%7s %7s %8s %7s %7s %7s %7s\n",
              "scene", "method", "ms/query", "rays", "words", "match", "ransac", "refine", "check",
              "feats", "matches", "iters", "retry");
  for (const Errors& e : all) {
    if (e.words_ms.empty()) continue;
    json.Row("stages");
    json.Add("scene", e.scene);
    json.Add("method", e.method);
    json.Add("ms_per_query", MedianOf(e.time_ms));
    json.Add("rays_ms", MedianOf(e.rays_ms));
    json.Add("words_ms", MedianOf(e.words_ms));
    json.Add("match_ms", MedianOf(e.matching_ms));
    json.Add("ransac_ms", MedianOf(e.ransac_ms));
    json.Add("refine_ms", MedianOf(e.refine_ms));
    json.Add("check_ms", MedianOf(e.check_ms));
    json.Add("feats", MedianOf(e.features));
    json.Add("matches", MedianOf(e.matches));
    json.Add("iters", MedianOf(e.iterations));
    json.Add("retry", e.retries);
    std::printf("%-14s %-19s %8.1f %7.2f %7.2f %7.2f %7.2f %7.2f %8.2f %7.0f %7.0f %7.0f %7zu\n",
                e.scene.c_str(), e.method.c_str(), MedianOf(e.time_ms), MedianOf(e.rays_ms),
                MedianOf(e.words_ms), MedianOf(e.matching_ms), MedianOf(e.ransac_ms),
                MedianOf(e.refine_ms), MedianOf(e.check_ms), MedianOf(e.features),
                MedianOf(e.matches), MedianOf(e.iterations), e.retries);
  }
  std::printf("\npose uncertainty (issue 22), LOCALIZED queries: share of true errors within the "
              "stated 68 %% bounds (the scenes' x-y plane and z axis; calibrated: 60-76 %%), NEES "
              "(calibrated: mean 6)\n");
  for (const Errors& e : all) {
    if (e.calibration.empty()) continue;
    const CalibrationSummary c = SummarizeCalibration(e.calibration);
    const CalibrationSummary r = SummarizeCalibration(e.calibration_with_reference);
    json.Row("pose_uncertainty");
    json.Add("scene", e.scene);
    json.Add("method", e.method);
    json.Add("queries", c.poses);
    json.Add("within_horizontal68_pct", c.within_horizontal_pct);
    json.Add("within_heading68_pct", c.within_heading_pct);
    json.Add("nees_mean", c.nees_mean);
    json.Add("reference_sigma_m", e.reference.sigma_position_m);
    json.Add("reference_sigma_deg", e.reference.sigma_rotation_rad * 180 / M_PI);
    json.Add("with_reference_within_horizontal68_pct", r.within_horizontal_pct);
    json.Add("with_reference_within_heading68_pct", r.within_heading_pct);
    json.Add("with_reference_nees_mean", r.nees_mean);
    std::printf("  %-14s %-19s %3zu  horizontal %5.1f %%  heading %5.1f %%  NEES mean %8.2f median %7.2f"
                "   | with the reference's error: %5.1f %%  %5.1f %%  NEES mean %6.2f median %6.2f\n",
                e.scene.c_str(), e.method.c_str(), c.poses, c.within_horizontal_pct,
                c.within_heading_pct, c.nees_mean, c.nees_median, r.within_horizontal_pct,
                r.within_heading_pct, r.nees_mean, r.nees_median);
  }
  std::printf("the reference's error: the ground truth of the map images against a bundle adjustment "
              "free to move them (after a similarity; per axis), added to the stated covariance\n");
  {
    std::string last;
    for (const Errors& e : all) {
      if (e.scene == last || e.reference.images == 0) continue;
      last = e.scene;
      std::printf("  %-14s %2zu images  position %.2f mm per axis (median %.2f, max %.2f mm 3D), "
                  "rotation %.4f deg per axis, scale %.5f\n",
                  e.scene.c_str(), e.reference.images, 1e3 * e.reference.sigma_position_m,
                  1e3 * e.reference.median_position_m, 1e3 * e.reference.max_position_m,
                  e.reference.sigma_rotation_rad * 180 / M_PI, e.reference.scale);
    }
  }
  if (!opencv_ms.empty())
    std::printf("opencv: query features from OpenCV's SIFT, %zu images, extraction %.0f ms per "
                "image (median; not in ms/query)\n", opencv_ms.size(), Percentile(opencv_ms, 0.5));
  if (!perturbed.empty()) {
    std::printf("\nwrong calibrations: the rig's last camera perturbed, every combination of the "
                "query images\n%-14s %-11s %-19s %7s %9s %9s %6s %6s %11s %11s\n",
                "scene", "method", "calibration", "queries", "localized", "suspected", "named",
                "wrong", "med_pos_3d", "max_pos_3d");
    for (const PerturbedRow& r : perturbed) {
      json.Row("wrong_calibrations");
      json.Add("scene", r.scene);
      json.Add("method", r.method);
      json.Add("calibration", r.perturbation);
      json.Add("queries", r.queries);
      json.Add("localized", r.localized);
      json.Add("suspected", r.suspected);
      json.Add("named", r.named);
      json.Add("wrong", r.wrong);
      json.Add("med_pos_3d_m", r.position_m.empty() ? NAN : Percentile(r.position_m, 0.5));
      json.Add("max_pos_3d_m", r.max_error_m);
    }
    for (const PerturbedRow& r : perturbed)
      std::printf("%-14s %-11s %-19s %7zu %9zu %9zu %6zu %6zu %10.4fm %10.4fm\n", r.scene.c_str(),
                  r.method.c_str(), r.perturbation.c_str(), r.queries, r.localized, r.suspected,
                  r.named, r.wrong, r.position_m.empty() ? NAN : Percentile(r.position_m, 0.5),
                  r.max_error_m);
    std::printf("suspected: queries naming a calibration suspect; named: names of the perturbed "
                "camera(s); wrong: LOCALIZED more than 0.25 m (3D) or 2 deg off\n");
  }
  if (!patches.empty()) {
    std::printf("\nimage windows: each query's features within a square window localized alone\n"
                "%-14s %6s %-11s %5s %8s %6s %6s %6s %9s %10s %6s\n", "scene", "window", "mode",
                "check", "windows", "right", "wrong", "far", "ambiguous", "amb_right", "other");
    for (const PatchRow& r : patches) {
      json.Row("image_windows");
      json.Add("scene", r.scene);
      json.Add("window_px", static_cast<size_t>(r.window));
      json.Add("mode", r.mode);
      json.Add("ambiguity_check", r.check ? "on" : "off");
      json.Add("windows", r.windows);
      json.Add("right", r.right);
      json.Add("wrong", r.wrong);
      json.Add("far", r.far);
      json.Add("ambiguous", r.ambiguous);
      json.Add("ambiguous_right", r.ambiguous_right);
      json.Add("other", r.other);
      std::printf("%-14s %6d %-11s %5s %8zu %6zu %6zu %6zu %9zu %10zu %6zu\n", r.scene.c_str(), r.window,
                  r.mode.c_str(), r.check ? "on" : "off", r.windows, r.right, r.wrong, r.far, r.ambiguous,
                  r.ambiguous_right, r.other);
    }
    std::printf("right / wrong: LOCALIZED within / beyond 0.25 m (3D) and 2 deg; far: LOCALIZED beyond 1 m or "
                "5 deg; ambiguous: REJECTED as ambiguous (amb_right: of them, the pose was within 0.25 m "
                "and 2 deg); other: every other failure\n");
  }
  if (!flags.GetString("json").empty()) json.Write(flags.GetString("json"));
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::LogToStderr();
  return rigloc::RunReportingInputErrors("rigloc-real-bench", [&] { return rigloc::Run(argc, argv); });
}

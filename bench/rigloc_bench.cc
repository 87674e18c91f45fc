// rigloc-bench: runs every localization mode on the same frames of the same seeded worlds in one
// run and prints one table (docs/BENCHMARKS.md). Worlds and maps are cached in --work-dir.
//
// Workloads:
//   onenorth  4 cameras (front, left, rear, right), a few hundred features each, sunny + overcast
//   robotcar  3 cameras (left, rear, right), ~4000 features each, overcast
//   carrig    6 cameras around a car, a sparse map from two rig frames (--rig-vs-cameras)
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <sstream>

#include "core/util/allocator.h"
#include "core/eval/calibration.h"
#include "core/eval/evaluation.h"
#include "core/localizer/localizer.h"
#include "core/pose/exposure_timing.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/sim/world.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/progress.h"
#include "core/util/timer.h"
#include "core/util/logging.h"
#include "bench/json_rows.h"
#include "bench/workloads.h"
#include "core/eval/calibration.h"

namespace rigloc {
namespace {

struct Row {
  std::string mode, condition;
  EvaluationSummary summary;
  std::vector<double> latency_ms, localized_latency_ms, rays_ms, words_ms, matching_ms, ransac_ms;
  std::vector<double> unshared_ms;  // latency less the rays and words every mode computes alike
  std::vector<double> features_matched, comparisons, iterations, matches;
  // Pose uncertainty (issue 22), per LOCALIZED frame with a valid covariance: whether the true
  // error is within the stated 68 % horizontal radius / heading bound, and the NEES.
  std::vector<CalibrationSample> calibration;
  // The same against where the rig was when the features were taken (conditions with long
  // exposures: their features are later than the frame's timestamp; groundtruth_at_exposure.txt).
  std::vector<CalibrationSample> calibration_at_exposure;
  // With the cameras' stated exposure timing (exposure_timing.txt) and the VIO's twist: the pose
  // moved to the frame's timestamp (core/pose/exposure_timing.h) against the truth there.
  std::vector<CalibrationSample> calibration_timed;
};

double Median(const std::vector<double>& v) { return Percentile(v, 0.5); }
double Mean(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x;
  return v.empty() ? 0.0 : sum / v.size();
}

void AddJson(const std::vector<Row>& rows, JsonRows* json) {
  for (const auto& r : rows) {
    const auto& s = r.summary;
    json->Row("modes");
    json->Add("workload", s.name);
    json->Add("mode", r.mode);
    json->Add("cond", r.condition);
    json->Add("loc_pct", s.num_frames ? 100.0 * s.num_estimates / s.num_frames : 0.0);
    const char* classes[] = {"within_2deg_0.25m_pct", "within_5deg_0.5m_pct", "within_10deg_5m_pct",
                             "within_15deg_10m_pct", "within_20deg_20m_pct"};
    for (int k = 0; k < 5; ++k) json->Add(classes[k], s.class_percentages[k]);
    json->Add("med_rot_deg", s.num_estimates ? s.median_rotation_error_deg : NAN);
    json->Add("med_pos_m", s.num_estimates ? s.median_position_error_m : NAN);
    json->Add("med_ms", Median(r.latency_ms));
    json->Add("mean_ms", Mean(r.latency_ms));
    json->Add("p90_ms", Percentile(r.latency_ms, 0.9));
    json->Add("p99_ms", Percentile(r.latency_ms, 0.99));
    json->Add("loc_med_ms", Median(r.localized_latency_ms));
    json->Add("rays_ms", Median(r.rays_ms));
    json->Add("words_ms", Median(r.words_ms));
    json->Add("match_ms", Median(r.matching_ms));
    json->Add("ransac_ms", Median(r.ransac_ms));
    json->Add("feats", Median(r.features_matched));
    json->Add("compars", Median(r.comparisons));
    json->Add("iters", Median(r.iterations));
    json->Add("matches", Median(r.matches));
    if (!r.calibration.empty()) {
      const CalibrationSummary calibration = SummarizeCalibration(r.calibration);
      json->Add("within_horizontal68_pct", calibration.within_horizontal_pct);
      json->Add("within_heading68_pct", calibration.within_heading_pct);
      json->Add("nees_mean", calibration.nees_mean);
    }
    if (!r.calibration_timed.empty()) {
      const CalibrationSummary calibration = SummarizeCalibration(r.calibration_timed);
      json->Add("timed_within_horizontal68_pct", calibration.within_horizontal_pct);
      json->Add("timed_within_heading68_pct", calibration.within_heading_pct);
      json->Add("timed_nees_mean", calibration.nees_mean);
    }
  }
}

void PrintTable(const std::vector<Row>& rows) {
  std::printf(
      "\n%-9s %-18s %-9s %6s %6s %6s %6s %6s %6s | %7s %7s %7s %7s %8s | %5s %6s %6s %6s | %6s %8s "
      "%6s %5s\n",
      "workload", "mode", "cond", "loc%", "2/.25", "5/.5", "10/5", "15/10", "20/20", "med_ms",
      "mean", "p90", "p99", "loc_med", "rays", "words", "match", "ransac", "feats", "compars", "iters",
      "match");
  for (const auto& r : rows) {
    const auto& s = r.summary;
    std::printf(
        "%-9s %-18s %-9s %6.1f %6.1f %6.1f %6.1f %6.1f %6.1f | %7.2f %7.2f %7.2f %7.2f %8.2f | "
        "%5.2f %6.2f %6.2f %6.2f | %6.0f %8.0f %6.0f %5.0f\n",
        s.name.c_str(), r.mode.c_str(), r.condition.c_str(),
        s.num_frames ? 100.0 * s.num_estimates / s.num_frames : 0.0, s.class_percentages[0],
        s.class_percentages[1], s.class_percentages[2], s.class_percentages[3],
        s.class_percentages[4], Median(r.latency_ms), Mean(r.latency_ms), Percentile(r.latency_ms, 0.9),
        Percentile(r.latency_ms, 0.99), Median(r.localized_latency_ms), Median(r.rays_ms), Median(r.words_ms),
        Median(r.matching_ms), Median(r.ransac_ms), Median(r.features_matched),
        Median(r.comparisons), Median(r.iterations), Median(r.matches));
  }
}

// --rig-vs-cameras: every frame localized as the rig and camera by camera (each camera alone,
// a 1-camera rig with its cam_from_rig), with and without guided refinement. Issue 23's target:
// the rig's position error at most the median of its cameras' errors.
struct RigVsCameras {
  std::string workload, condition, method;
  size_t frames = 0, rig_localized = 0, camera_localized = 0, camera_attempts = 0;
  size_t compared = 0, rig_not_worse = 0;  // frames with a rig pose and >= 1 camera pose
  std::vector<double> rig_error_m, camera_median_error_m, ratio;
  std::vector<double> rig_along_m, camera_along_m;  // error along the rig's x axis (travel)
};

// Every camera's cam_from_rig moved by `metres` and turned by `radians`, in random directions
// (seeded): a calibration as good as a real one, not perfect.
RigCalibration WithCalibrationError(RigCalibration rig, double metres, double radians) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> normal(0, 1);
  auto direction = [&] { return Eigen::Vector3d(normal(rng), normal(rng), normal(rng)).normalized(); };
  for (RigCamera& camera : rig.cameras) {
    const Eigen::Quaterniond turn(Eigen::AngleAxisd(radians, direction()));
    camera.cam_from_rig.rotation = turn * camera.cam_from_rig.rotation;
    camera.cam_from_rig.translation = turn * camera.cam_from_rig.translation + metres * direction();
  }
  return rig;
}

void RunRigVsCameras(const std::string& name, const std::string& condition, const Map& map,
                     const std::shared_ptr<const MapIndex>& index, const LocalizerOptions& base,
                     QueryTraversal traversal, const std::vector<StampedPose>& truth,
                     double calibration_error_m, double calibration_error_rad,
                     std::vector<RigVsCameras>* out) {
  // The true calibration evaluates the cameras; the localizer gets the erroneous one.
  const RigCalibration true_rig = traversal.rig;
  traversal.rig = WithCalibrationError(traversal.rig, calibration_error_m, calibration_error_rad);
  for (const bool guided : {false, true}) {
    LocalizerOptions options = base;
    options.mode = LocalizationMode::kRig;
    options.guided_refinement = guided;
    const Localizer localizer(map, options, index);
    RigVsCameras row;
    row.workload = name;
    row.condition = condition;
    row.method = guided ? "rig mode +g" : "rig mode";
    Progress progress(name + " " + condition + " " + row.method + ": rig vs cameras", truth.size());
    for (size_t f = 0; f < truth.size(); ++f) {
      const RigFrame& frame = traversal.frames[f];
      const Rigid3d& world_from_rig = truth[f].world_from_rig;
      const Eigen::Matrix3d rig_from_world_rotation = world_from_rig.rotation.inverse().toRotationMatrix();
      ++row.frames;
      const LocalizationResult rig = localizer.Localize(traversal.rig, frame);
      std::vector<double> camera_errors;
      for (size_t c = 0; c < traversal.rig.cameras.size(); ++c) {
        RigCalibration one;
        one.cameras.push_back(traversal.rig.cameras[c]);
        RigFrame alone;
        alone.timestamp = frame.timestamp;
        alone.cameras.push_back(frame.cameras[c]);
        ++row.camera_attempts;
        const LocalizationResult result = localizer.Localize(one, alone);
        if (!result.success()) continue;
        ++row.camera_localized;
        const Rigid3d cam_from_rig = true_rig.cameras[c].cam_from_rig;
        const Eigen::Vector3d estimate = (result.world_from_rig() * cam_from_rig.Inverse()).translation;
        const Eigen::Vector3d actual = (world_from_rig * cam_from_rig.Inverse()).translation;
        camera_errors.push_back((estimate - actual).norm());
        row.camera_along_m.push_back((rig_from_world_rotation * (estimate - actual)).x());
      }
      if (!rig.success()) {
        progress.Update(f + 1);
        continue;
      }
      ++row.rig_localized;
      const Eigen::Vector3d offset = rig.world_from_rig().translation - world_from_rig.translation;
      row.rig_error_m.push_back(offset.norm());
      row.rig_along_m.push_back((rig_from_world_rotation * offset).x());
      if (!camera_errors.empty()) {
        const double median = Percentile(camera_errors, 0.5);
        ++row.compared;
        row.rig_not_worse += offset.norm() <= median;
        row.camera_median_error_m.push_back(median);
        row.ratio.push_back(offset.norm() / std::max(median, 1e-9));
      }
      progress.Update(f + 1);
    }
    progress.Done();
    out->push_back(std::move(row));
  }
}

void PrintRigVsCameras(const std::vector<RigVsCameras>& rows, JsonRows* json) {
  for (const auto& r : rows) {
    json->Row("rig_vs_cameras");
    json->Add("workload", r.workload);
    json->Add("cond", r.condition);
    json->Add("method", r.method);
    json->Add("frames", r.frames);
    json->Add("rig_loc", r.rig_localized);
    json->Add("cams_loc", r.camera_localized);
    json->Add("cams_attempted", r.camera_attempts);
    json->Add("rig_med_m", r.rig_error_m.empty() ? NAN : Median(r.rig_error_m));
    json->Add("cams_med_m", r.camera_median_error_m.empty() ? NAN : Median(r.camera_median_error_m));
    json->Add("ratio", r.ratio.empty() ? NAN : Median(r.ratio));
    json->Add("rig_not_worse", r.rig_not_worse);
    json->Add("compared", r.compared);
    json->Add("rig_along_m", Mean(r.rig_along_m));
    json->Add("cams_along_m", Mean(r.camera_along_m));
  }
  std::printf("\n%-9s %-9s %-12s %6s %7s %9s %10s %11s %9s %10s %10s %11s\n", "workload", "cond",
              "method", "frames", "rig_loc", "cams_loc", "rig_med_m", "cams_med_m", "ratio",
              "rig<=cams", "rig_along", "cams_along");
  for (const auto& r : rows)
    std::printf("%-9s %-9s %-12s %6zu %7zu %4zu/%-4zu %10.4f %11.4f %8.2fx %5zu/%-4zu %+10.4f %+11.4f\n",
                r.workload.c_str(), r.condition.c_str(), r.method.c_str(), r.frames,
                r.rig_localized, r.camera_localized, r.camera_attempts,
                r.rig_error_m.empty() ? NAN : Median(r.rig_error_m),
                r.camera_median_error_m.empty() ? NAN : Median(r.camera_median_error_m),
                r.ratio.empty() ? NAN : Median(r.ratio), r.rig_not_worse, r.compared,
                Mean(r.rig_along_m), Mean(r.camera_along_m));
  std::printf("rig_med_m: median rig position error; cams_med_m: median over frames of the median "
              "of the cameras' own position errors (each camera alone); ratio: median of rig / "
              "cameras per frame; rig<=cams: frames where the rig is no worse than the median "
              "camera; *_along: mean signed error along the rig's x axis (direction of travel)\n");
}

int Run(int argc, char** argv) {
  Flags flags(
      "rigloc-bench [--workload onenorth|onenorth-dense|robotcar|carrig|all] [--work-dir DIR] [--frames N]\n"
      "Runs all localization modes on the same frames and prints one table.");
  flags.AddString("workload", "all", "onenorth, onenorth-dense, robotcar, carrig or all (the first three)");
  flags.AddString("work-dir", "out/bench", "cache for worlds and maps");
  flags.AddInt("frames", 0, "frames per condition (0 = all)");
  flags.AddString("modes", "rig,active-search-gc,exhaustive,active-search-mono",
                  "comma-separated modes");
  flags.AddBool("parallel", false, "rig mode: pose estimation on its own thread");
  flags.AddInt("batch-size", 8, "rig mode: matches per batch handed to pose estimation");
  flags.AddBool("adapt-refinement-threshold", true,
                "the last refinement and the covariance take the inliers within three measured sigmas "
                "when that is wider than the threshold (LocalizerOptions::adapt_refinement_threshold)");
  flags.AddBool("ambiguity-check", true,
                "reject a pose that a distinct pose fits as well, and put off early acceptance of one "
                "in rig mode (LocalizerOptions::ambiguity)");
  flags.AddBool("local-optimization", true,
                "rig mode: local optimization of the best RANSAC hypothesis (beyond the paper)");
  flags.AddInt("word-threads", 2, "threads assigning features to words (every mode)");
  flags.AddBool("prior", true, "also run every mode with the traversal's GPS priors (+prior rows)");
  flags.AddString("conditions", "", "comma-separated conditions to run (default: all of each workload's)");
  flags.AddInt("repeats", 1,
               "traversals per condition: with N > 1 each condition is also driven as NAME-2 .. NAME-N "
               "(new draws of its noise, GPS and VIO; a world cached as <workload>-xN) and the "
               "calibration is also summarized over all N");
  flags.AddString("per-frame", "", "also write one CSV line per (mode, frame) to this file");
  flags.AddString("json", "", "also write every printed row to this file as JSON (docs/BENCHMARKS.md)");
  flags.AddDouble("calibration-error-m", 0,
                  "--rig-vs-cameras: move every camera's cam_from_rig by this much (random "
                  "directions, seeded) before localizing");
  flags.AddDouble("calibration-error-deg", 0,
                  "--rig-vs-cameras: and turn it by this much");
  flags.AddDouble("calibration-sigma-m", 0,
                  "the localizer's calibration uncertainty, metres (0: the calibration is trusted)");
  flags.AddDouble("calibration-sigma-deg", 0, "the localizer's calibration uncertainty, degrees");
  flags.AddBool("rig-vs-cameras", false,
                "instead of the modes: localize every frame as the rig and each camera alone "
                "(rig mode, with and without guided refinement) and compare their position errors");
  if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
    std::cout << flags.Help();
    return 0;
  }
  std::vector<std::string> workloads;
  if (flags.GetString("workload") == "all")
    workloads = {"onenorth", "onenorth-dense", "robotcar"};
  else
    workloads = {flags.GetString("workload")};
  std::vector<LocalizationMode> modes;
  {
    std::stringstream stream(flags.GetString("modes"));
    std::string name;
    while (std::getline(stream, name, ',')) modes.push_back(ModeFromName(name));
  }
  RIGLOC_CHECK_INPUT(!modes.empty(), "flag --modes is empty");
  RIGLOC_CHECK_INPUT(flags.GetInt("repeats") >= 1 && flags.GetInt("repeats") <= 99,
                     "flag --repeats must be within 1-99 (traversals per condition), got ", flags.GetInt("repeats"));
  const int repeats = static_cast<int>(flags.GetInt("repeats"));
  std::vector<std::string> only_conditions;
  {
    std::stringstream stream(flags.GetString("conditions"));
    std::string name;
    while (std::getline(stream, name, ',')) {
      ConditionByName(name);  // an unknown name is an error before any world is built
      bool run_somewhere = false;
      std::string known;
      for (const auto& workload : workloads)
        for (const auto& condition : MakeWorkload(workload).sim.conditions) {
          run_somewhere |= condition == name;
          known += (known.empty() ? "" : ", ") + workload + " " + condition;
        }
      RIGLOC_CHECK_INPUT(run_somewhere, "flag --conditions: no selected workload has condition '",
                         name, "' (", known, ")");
      only_conditions.push_back(name);
    }
  }
  // Every flag is checked before any world is built.
  LocalizerOptions base;
  base.parallel = flags.GetBool("parallel");
  base.iterative_ransac.local_optimization = flags.GetBool("local-optimization");
  base.word_threads = static_cast<int>(flags.GetInt("word-threads"));
  base.calibration_uncertainty.translation_m = flags.GetDouble("calibration-sigma-m");
  base.calibration_uncertainty.rotation_rad = flags.GetDouble("calibration-sigma-deg") * M_PI / 180;
  RIGLOC_CHECK_INPUT(flags.GetInt("batch-size") >= 1, "flag --batch-size must be >= 1, got ",
                     flags.GetInt("batch-size"));
  base.batch_size = static_cast<size_t>(flags.GetInt("batch-size"));
  base.adapt_refinement_threshold = flags.GetBool("adapt-refinement-threshold");
  if (!flags.GetBool("ambiguity-check")) {
    base.ambiguity.samples = 0;
    base.iterative_ransac.ambiguity.samples = 0;
  }
  {
    std::string error;
    RIGLOC_CHECK_INPUT(base.IsValid(&error), "localizer options: ", error);
  }
  std::ofstream per_frame;
  if (!flags.GetString("per-frame").empty()) {
    per_frame.open(flags.GetString("per-frame"));
    RIGLOC_CHECK_INPUT(per_frame.good(), "flag --per-frame: cannot write '",
                       flags.GetString("per-frame"), "'");
    per_frame << "workload,condition,mode,frame,status,total_ms,rays_ms,words_ms,matching_ms,"
                 "ransac_ms,refine_ms,features_matched,matches,back_matches,inliers,"
                 "ransac_iterations,comparisons,prior_ms,check_ms,exhaustive_retry,nees,"
                 "horizontal_error_m,horizontal68_m,heading_error_deg,heading68_deg,nees_at_exposure,"
                 "ambiguity_deferrals,reason\n";
  }
  std::vector<Row> rows;
  std::vector<RigVsCameras> rig_vs_cameras;
  for (const auto& name : workloads) {
    const Workload workload = MakeWorkload(name, repeats);
    const std::string dir = WorkloadDir(flags.GetString("work-dir"), name, repeats);
    Prepare(workload, dir);
    Map map = ReadMapFile(dir + "/map.rlm");
    Timer index_timer;
    const auto index = BuildIndexReleasingStoredNeighbors(&map, base.num_neighbors, 2);
    spdlog::info("{}: map {} points, {} entries; index built in {:.0f} ms", name, map.num_points(),
                 map.num_entries(), index_timer.ElapsedMs());
    for (const auto& condition : workload.sim.conditions) {
      if (!only_conditions.empty() &&
          std::find(only_conditions.begin(), only_conditions.end(), RepeatedCondition(condition)) ==
              only_conditions.end())
        continue;
      const std::string query_dir = dir + "/world/queries/" + condition;
      const QueryTraversal traversal = ReadQueryTraversal(query_dir);
      const auto ground_truth = ReadTumFile(query_dir + "/groundtruth.txt");
      size_t n = traversal.frames.size();
      if (flags.GetInt("frames") > 0) n = std::min<size_t>(n, flags.GetInt("frames"));
      const std::vector<StampedPose> truth(ground_truth.begin(), ground_truth.begin() + n);
      std::vector<StampedPose> truth_at_exposure;
      if (std::filesystem::exists(query_dir + "/groundtruth_at_exposure.txt")) {
        truth_at_exposure = ReadTumFile(query_dir + "/groundtruth_at_exposure.txt");
        RIGLOC_CHECK_INPUT(truth_at_exposure.size() >= n, query_dir,
                           "/groundtruth_at_exposure.txt: fewer poses than frames");
      }
      if (flags.GetBool("rig-vs-cameras")) {
        RunRigVsCameras(name, condition, map, index, base, traversal, truth,
                        flags.GetDouble("calibration-error-m"),
                        flags.GetDouble("calibration-error-deg") * M_PI / 180, &rig_vs_cameras);
        continue;
      }
      // Runs: every mode without prior, then (with --prior) every mode with the GPS prior.
      const size_t runs = modes.size() * (flags.GetBool("prior") ? 2 : 1);
      std::vector<Row> condition_rows(runs);
      std::vector<std::vector<StampedPose>> estimates(runs);
      std::vector<Localizer> localizers;
      for (auto mode : modes) {
        LocalizerOptions options = base;
        options.mode = mode;
        localizers.emplace_back(map, options, index);
      }
      RIGLOC_CHECK_INPUT(!flags.GetBool("prior") || traversal.gps.size() >= n, query_dir,
                         ": --prior needs a GPS prior per frame");
      Progress progress(name + " " + condition, n);
      for (size_t f = 0; f < n; ++f) {
        // Modes interleaved frame by frame, so they see the same machine state.
        for (size_t m = 0; m < runs; ++m) {
          const bool with_prior = m >= modes.size();
          const size_t mode_index = m % modes.size();
          const PosePrior prior = PriorFromGps(traversal.gps[f]);
          const LocalizationResult result = localizers[mode_index].Localize(
              traversal.rig, traversal.frames[f], modes[mode_index], with_prior ? &prior : nullptr);
          Row& row = condition_rows[m];
          const auto& s = result.stats;
          row.latency_ms.push_back(s.time_total_ms);
          if (result.success()) {
            row.localized_latency_ms.push_back(s.time_total_ms);
            estimates[m].push_back({traversal.frames[f].timestamp, result.world_from_rig()});
            if (result.uncertainty.valid)
            {
              row.calibration.push_back(
                  SampleCalibration(result.uncertainty, result.world_from_rig(), truth[f].world_from_rig));
              if (!truth_at_exposure.empty())
                row.calibration_at_exposure.push_back(SampleCalibration(
                    result.uncertainty, result.world_from_rig(), truth_at_exposure[f].world_from_rig));
              const RigFrame& frame = traversal.frames[f];
              if (frame.exposure.stated() && frame.twist) {
                Rigid3d moved = result.world_from_rig();
                PoseUncertainty uncertainty = result.uncertainty;
                MoveToFrameTimestamp(frame.exposure, *frame.twist, &moved, &uncertainty);
                if (uncertainty.valid)
                  row.calibration_timed.push_back(
                      SampleCalibration(uncertainty, moved, truth[f].world_from_rig));
              }
            }
          }
          row.rays_ms.push_back(s.time_rays_ms);
          row.words_ms.push_back(s.time_words_ms);
          row.unshared_ms.push_back(s.time_total_ms - s.time_words_ms - s.time_rays_ms);
          row.matching_ms.push_back(s.time_matching_ms);
          row.ransac_ms.push_back(s.time_ransac_ms + s.time_refine_ms);
          row.features_matched.push_back(static_cast<double>(s.features_matched));
          row.comparisons.push_back(static_cast<double>(s.descriptor_comparisons));
          row.iterations.push_back(s.ransac_iterations);
          row.matches.push_back(static_cast<double>(s.num_matches));
          if (per_frame.is_open())
            per_frame << name << ',' << condition << ',' << ModeName(modes[mode_index])
                      << (with_prior ? "+prior" : "") << ',' << f << ','
                      << StatusName(result.status) << ',' << s.time_total_ms << ','
                      << s.time_rays_ms << ',' << s.time_words_ms << ',' << s.time_matching_ms
                      << ',' << s.time_ransac_ms << ',' << s.time_refine_ms << ','
                      << s.features_matched << ',' << s.num_matches << ',' << s.back_matches
                      << ',' << s.num_inliers << ',' << s.ransac_iterations << ','
                      << s.descriptor_comparisons << ',' << s.time_prior_ms << ','
                      << s.time_check_ms << ',' << s.exhaustive_retry << ',';
          if (per_frame.is_open()) {
            // The stated uncertainty against the truth (empty without a covariance).
            if (result.success() && result.uncertainty.valid) {
              const CalibrationSample sample =
                  SampleCalibration(result.uncertainty, result.world_from_rig(), truth[f].world_from_rig);
              per_frame << sample.nees << ',' << sample.horizontal_error_m << ',' << sample.horizontal_m << ','
                        << sample.heading_error_rad * 180 / M_PI << ',' << sample.heading_rad * 180 / M_PI << ',';
              if (!truth_at_exposure.empty())
                per_frame << SampleCalibration(result.uncertainty, result.world_from_rig(),
                                               truth_at_exposure[f].world_from_rig).nees;
            } else {
              per_frame << ",,,,,";
            }
            per_frame << ',' << s.ambiguity_deferrals << ',' << QuoteCsv(result.reason) << '\n';
          }
        }
        progress.Update(f + 1);
      }
      progress.Done();
      for (size_t m = 0; m < runs; ++m) {
        Row& row = condition_rows[m];
        row.mode = ModeName(modes[m % modes.size()]) + (m >= modes.size() ? "+prior" : "");
        row.condition = condition;
        row.summary = Evaluate(name, truth, estimates[m], {});
        rows.push_back(std::move(row));
      }
    }
  }
  JsonRows json;
  if (flags.GetBool("rig-vs-cameras")) {
    PrintRigVsCameras(rig_vs_cameras, &json);
    if (!flags.GetString("json").empty()) json.Write(flags.GetString("json"));
    return 0;
  }
  PrintTable(rows);
  AddJson(rows, &json);
  std::printf("\npose uncertainty (issue 22), LOCALIZED frames: share of true errors within the "
              "stated 68 %% bounds (calibrated: 60-76 %%), mean NEES (calibrated: 6), median "
              "stated horizontal radius, mean NEES of the rotation and the translation alone (rot, "
              "trans; calibrated: 3); in brackets, where a calibrated estimator's shares fall 95 %% "
              "of the time with this many frames (binomial, their effective number):\n");
  auto print_line = [](const std::string& workload, const std::string& condition, const std::string& mode,
                       const CalibrationSummary& calibration, const char* tag) {
    const double effective = std::min(calibration.effective_horizontal, calibration.effective_heading);
    std::printf("  %-9s %-11s %-18s frames %4zu  horizontal %5.1f %%  heading %5.1f %%  NEES mean %7.2f "
                "median %6.2f  h68 %.4f m  rot %.2f trans %.2f  (68+-%.1f)%s\n",
                workload.c_str(), condition.c_str(), mode.c_str(), calibration.poses,
                calibration.within_horizontal_pct, calibration.within_heading_pct, calibration.nees_mean,
                calibration.nees_median, calibration.horizontal_m_median, calibration.nees_rotation_mean,
                calibration.nees_translation_mean, CalibratedShareHalfWidthPct(effective), tag);
  };
  // One line per row of a set of samples, under `header` (printed before the first line).
  auto print_set = [&](std::vector<CalibrationSample> Row::*samples, const char* header, const char* tag) {
    bool any = false;
    for (const auto& r : rows) {
      if ((r.*samples).empty()) continue;
      if (!any && header) std::printf("%s\n", header);
      any = true;
      print_line(r.summary.name, r.condition, r.mode, SummarizeCalibration(r.*samples), tag);
    }
    if (repeats <= 1 || !any) return;
    // The same over all traversals of each condition.
    std::vector<std::string> done;
    for (const auto& r : rows) {
      const std::string key = r.summary.name + " " + RepeatedCondition(r.condition) + " " + r.mode;
      if (std::find(done.begin(), done.end(), key) != done.end()) continue;
      done.push_back(key);
      std::vector<CalibrationSample> pooled;
      for (const auto& other : rows)
        if (other.summary.name == r.summary.name && other.mode == r.mode &&
            RepeatedCondition(other.condition) == RepeatedCondition(r.condition))
          pooled.insert(pooled.end(), (other.*samples).begin(), (other.*samples).end());
      if (pooled.empty()) continue;
      const CalibrationSummary calibration = SummarizeCalibration(pooled);
      print_line(r.summary.name, RepeatedCondition(r.condition) + " x" + std::to_string(repeats), r.mode,
                 calibration, tag);
      json.Row("calibration");
      json.Add("workload", r.summary.name);
      json.Add("condition", RepeatedCondition(r.condition));
      json.Add("traversals", static_cast<double>(repeats));
      json.Add("mode", r.mode);
      json.Add("set", std::string(*tag ? tag + 2 : "timestamp"));
      json.Add("poses", static_cast<double>(calibration.poses));
      json.Add("within_horizontal68_pct", calibration.within_horizontal_pct);
      json.Add("within_heading68_pct", calibration.within_heading_pct);
      json.Add("nees_mean", calibration.nees_mean);
      json.Add("effective_poses", std::min(calibration.effective_horizontal, calibration.effective_heading));
    }
  };
  print_set(&Row::calibration, nullptr, "");
  print_set(&Row::calibration_at_exposure,
            "the same against where the rig was when the features were taken (long exposures):",
            "  at exposure");
  print_set(&Row::calibration_timed,
            "the same with the cameras' stated exposure timing (exposure_timing.txt) and the VIO's "
            "twist, the pose moved to the timestamp:",
            "  timed");
  if (!flags.GetString("json").empty()) json.Write(flags.GetString("json"));
  // Ratios against the baselines measured in the same run (medians).
  std::printf("\nmedian-latency ratios (baseline / rig; of the means in brackets; of the medians "
              "without the rays and words all modes share), same run:\n");
  for (const auto& r : rows) {
    if (r.mode != "rig" && r.mode != "rig+prior") continue;
    const bool prior = r.mode == "rig+prior";
    for (const auto& b : rows) {
      if (b.summary.name != r.summary.name || b.condition != r.condition || b.mode == r.mode) continue;
      if ((b.mode.find("+prior") != std::string::npos) != prior) continue;
      std::printf("  %-9s %-11s %-18s %6.2fx (%5.2fx; unshared %5.2fx)   within 10deg/5m: rig %5.1f%% vs %5.1f%%\n",
                  r.summary.name.c_str(), r.condition.c_str(), b.mode.c_str(),
                  Median(b.latency_ms) / std::max(1e-9, Median(r.latency_ms)),
                  Mean(b.latency_ms) / std::max(1e-9, Mean(r.latency_ms)),
                  Median(b.unshared_ms) / std::max(1e-9, Median(r.unshared_ms)),
                  r.summary.class_percentages[2], b.summary.class_percentages[2]);
    }
  }
  std::printf("\nwith vs without prior, same run (median descriptor comparisons, within 20deg/20m):\n");
  for (const auto& r : rows) {
    if (r.mode.find("+prior") == std::string::npos) continue;
    const std::string base_mode = r.mode.substr(0, r.mode.size() - 6);
    for (const auto& b : rows) {
      if (b.summary.name != r.summary.name || b.condition != r.condition || b.mode != base_mode) continue;
      std::printf("  %-9s %-11s %-18s comparisons %8.0f -> %8.0f (%5.1fx fewer)   20deg/20m %5.1f%% -> %5.1f%% (%+.1f points)\n",
                  r.summary.name.c_str(), r.condition.c_str(), base_mode.c_str(), Median(b.comparisons),
                  Median(r.comparisons), Median(b.comparisons) / std::max(1.0, Median(r.comparisons)),
                  b.summary.class_percentages[4], r.summary.class_percentages[4],
                  r.summary.class_percentages[4] - b.summary.class_percentages[4]);
    }
  }
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();  // before any thread starts (core/util/allocator.h)
  rigloc::LogToStderr();
  return rigloc::RunReportingInputErrors("rigloc-bench", [&] { return rigloc::Run(argc, argv); });
}

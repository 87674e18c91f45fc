// rigloc-fusion-bench: streams the onenorth (demo) world's traversals through the server's
// SessionRegistry in-process, paced at --speed times real time, and prints per variant and
// condition: ATE / RPE of the fused, localization-only and VIO-only trajectories, the
// localizations' rate, latency and comparisons, window optimization times and the server-side
// time per VIO update (docs/BENCHMARKS.md). Variants: the full fusion, without the VIO scale
// estimate, without the VIO-predicted prior (GPS priors only), without any prior, without the
// yaw-rate bias estimate.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdio>
#include <iostream>
#include <map>
#include <mutex>
#include <optional>
#include <random>
#include <sstream>
#include <thread>

#include "core/util/allocator.h"
#include "bench/json_rows.h"
#include "bench/workloads.h"
#include "core/eval/calibration.h"
#include "core/eval/chart.h"
#include "core/eval/evaluation.h"
#include "core/eval/trajectory.h"
#include "core/map/map_file.h"
#include "core/util/error.h"
#include "core/util/flags.h"
#include "core/util/progress.h"
#include "core/util/strings.h"
#include "core/util/logging.h"
#include "proto/convert.h"
#include "server/session_registry.h"

namespace rigloc {
namespace {

class CollectingSink : public ResponseSink {
 public:
  void Send(v1::SessionResponse response) override {
    std::lock_guard<std::mutex> lock(mutex);
    responses.push_back(std::move(response));
  }
  void End() override {}
  std::mutex mutex;
  std::vector<v1::SessionResponse> responses;
};

struct Variant {
  std::string name;
  bool scale = true, predicted_prior = true, gps = true, bias = true;
};

struct Result {
  std::string variant, condition;
  std::string vio_noise = "file";  // the traversal's own VIO, or the sweep's noise scale
  double vio_noise_scale = 1;
  TrajectoryMetrics fused, localization, vio;
  double localized_percent = 0;
  double fusion_bound_m = 0;  // CausalFusionAteBound for this VIO noise and localization ATE
  std::vector<double> localization_ms, comparisons, solve_ms;
  v1::SessionStats stats;
  // The stated uncertainty of the camera-rate poses against the truth (issue 22).
  std::vector<CalibrationSample> fused_calibration, gps_calibration;
  std::vector<double> gate_distances;  // of the accepted localizations
};

// The truth at `timestamp` (within 1 ms), if there is one.
const StampedPose* TruthAt(const std::vector<StampedPose>& truth, double timestamp) {
  const auto it = std::lower_bound(truth.begin(), truth.end(), timestamp - 1e-3,
                                   [](const StampedPose& pose, double t) { return pose.timestamp < t; });
  return it != truth.end() && std::abs(it->timestamp - timestamp) <= 1e-3 ? &*it : nullptr;
}

Result RunSession(const MapStore& maps, const Variant& variant, const std::string& query_dir,
                  const std::string& condition, double speed, size_t max_frames,
                  const SlidingWindowOptions& window, const SimOptions& sim,
                  std::optional<double> vio_noise_scale, bool exposure_timing) {
  QueryTraversal traversal = ReadQueryTraversal(query_dir);
  if (!exposure_timing)
    for (RigFrame& frame : traversal.frames) {
      frame.exposure = {};
      frame.twist.reset();
    }
  std::vector<StampedPose> truth = ReadTumFile(query_dir + "/groundtruth_vio.txt");
  if (vio_noise_scale) {
    // The sweep: the same error model with its white noise and bias walk scaled, drawn from one
    // seed for every scale (so the rows differ by the scale alone).
    SimOptions scaled = sim;
    scaled.vio_translation_noise *= *vio_noise_scale;
    scaled.vio_rotation_noise *= *vio_noise_scale;
    scaled.vio_yaw_bias_walk *= *vio_noise_scale;
    std::mt19937_64 rng(sim.seed + std::hash<std::string>()(condition));
    traversal.vio = SimulateVio(truth, scaled, rng);
  }
  SessionOptions options;
  options.threads = 1;
  options.fusion.window = window;
  options.fusion.window.estimate_vio_scale = variant.scale;
  options.fusion.window.estimate_yaw_rate_bias = variant.bias;
  options.fusion.predict_prior = variant.predicted_prior;
  SessionRegistry manager(maps, options);
  const StreamId stream = manager.NewStream();
  auto sink = std::make_shared<CollectingSink>();
  v1::OpenSession open;
  open.set_vehicle_id("bench");
  ToProto(traversal.rig, open.mutable_rig());
  const auto opened = manager.Open(open, "bench", stream, sink);
  RIGLOC_CHECK_INPUT(opened.session != nullptr, "bench session: ", opened.error);
  const size_t num_frames = max_frames > 0 ? std::min(max_frames, traversal.frames.size())
                                           : traversal.frames.size();
  const double t_end = traversal.frames[num_frames - 1].timestamp;
  const double t0 = traversal.vio.front().timestamp_prev;
  const auto start = std::chrono::steady_clock::now();
  size_t next_frame = 0, next_gps = 0, motions = 0;
  Progress progress("fusion " + variant.name + " " + condition, num_frames);
  v1::SessionRequest request;
  for (const VioMotion& motion : traversal.vio) {
    if (motion.timestamp_curr > t_end + 1e-9) break;
    if (speed > 0)
      std::this_thread::sleep_until(start + std::chrono::microseconds(static_cast<long long>(
                                                (motion.timestamp_curr - t0) / speed * 1e6)));
    while (variant.gps && next_gps < traversal.gps.size() &&
           traversal.gps[next_gps].timestamp <= motion.timestamp_curr + 1e-9) {
      const GpsPrior& gps = traversal.gps[next_gps++];
      request.Clear();
      request.mutable_gps()->set_timestamp(gps.timestamp);
      ToProto(gps, request.mutable_gps()->mutable_prior());
      if (gps.sigma_position > 0) request.mutable_gps()->set_sigma_position_m(gps.sigma_position);
      if (gps.sigma_heading > 0) request.mutable_gps()->set_sigma_heading_deg(gps.sigma_heading * 180 / M_PI);
      opened.session->Handle(stream, request);
    }
    request.Clear();
    ToProto(motion, request.mutable_vio());
    opened.session->Handle(stream, request);
    ++motions;
    while (next_frame < num_frames &&
           traversal.frames[next_frame].timestamp <= motion.timestamp_curr + 1e-9) {
      request.Clear();
      ToProto(traversal.frames[next_frame++], request.mutable_frame());
      opened.session->Handle(stream, request);
      progress.Update(next_frame);
    }
    if (speed == 0) manager.WaitIdle();
  }
  manager.WaitIdle();
  progress.Done();
  Result result;
  if (vio_noise_scale) {
    result.vio_noise_scale = *vio_noise_scale;
    char text[32];
    std::snprintf(text, sizeof(text), "%g", *vio_noise_scale);
    result.vio_noise = text;
  }
  result.variant = variant.name;
  result.condition = condition;
  result.stats = opened.session->Stats();
  std::vector<StampedPose> fused, localizations;
  std::lock_guard<std::mutex> lock(sink->mutex);
  while (!truth.empty() && truth.back().timestamp > t_end + 1e-6) truth.pop_back();
  for (const auto& response : sink->responses) {
    if (response.has_fused() && response.fused().source() != v1::POSE_SOURCE_NONE) {
      const Rigid3d pose = FromProto(response.fused().world_from_rig(), "fused");
      const bool from_window = response.fused().source() == v1::POSE_SOURCE_FUSED;
      if (from_window) fused.push_back({response.fused().timestamp(), pose});
      const PoseUncertainty uncertainty = UncertaintyFromProto(response.fused().covariance(), pose, "fused.covariance");
      const StampedPose* actual = TruthAt(truth, response.fused().timestamp());
      if (uncertainty.valid && actual)
        (from_window ? result.fused_calibration : result.gps_calibration)
            .push_back(SampleCalibration(uncertainty, pose, actual->world_from_rig));
    }
    if (response.has_deferred()) {  // decided once the VIO reached it (a stated exposure delay)
      const v1::DeferredDecision& deferred = response.deferred();
      if (deferred.fusion() == v1::FUSION_DECISION_ACCEPTED && deferred.gate_threshold() > 0)
        result.gate_distances.push_back(deferred.gate_distance());
      if (deferred.window_solve_ms() > 0) result.solve_ms.push_back(deferred.window_solve_ms());
    }
    if (!response.has_frame()) continue;
    if (response.frame().fusion() == v1::FUSION_DECISION_ACCEPTED && response.frame().gate_threshold() > 0)
      result.gate_distances.push_back(response.frame().gate_distance());
    const auto& localization = response.frame().localization();
    result.localization_ms.push_back(localization.stats().time_total_ms());
    result.comparisons.push_back(static_cast<double>(localization.stats().descriptor_comparisons()));
    if (response.frame().window_solve_ms() > 0) result.solve_ms.push_back(response.frame().window_solve_ms());
    if (localization.status() == v1::LOCALIZATION_STATUS_LOCALIZED)
      localizations.push_back({localization.timestamp(), FromProto(localization.world_from_rig(), "loc")});
  }
  result.localized_percent = 100.0 * localizations.size() / num_frames;
  result.fused = EvaluateTrajectory("fused", truth, fused);
  result.localization = EvaluateTrajectory("localization", truth, localizations);
  result.vio = EvaluateTrajectory("vio-only", truth, IntegrateVio(truth.front(), traversal.vio));
  // The best causal fusion of this VIO's white noise with localizations of this ATE, at the
  // mean number of VIO steps per localization (unlocalized frames widen it).
  if (!localizations.empty() && result.localization.ate_rmse_m > 0)
    result.fusion_bound_m = CausalFusionAteBound(
        sim.vio_translation_noise * vio_noise_scale.value_or(1.0), result.localization.ate_rmse_m,
        std::max(1.0, static_cast<double>(motions) / localizations.size()));
  return result;
}

// The sweep's chart: per variant and condition the fused ATE against the VIO noise factor, with
// the localizations' ATE and half of it (the target) per condition.
void PlotSweep(const Flags& flags, const std::vector<Result>& results) {
  ChartPanel panel;
  panel.y_label = "horizontal ATE [m]";
  panel.log_y = true;
  panel.y_min = 0.002;
  panel.y_max = 0.1;
  std::map<std::string, size_t> index;
  auto series = [&](const std::string& name) -> ChartSeries& {
    if (!index.count(name)) {
      index[name] = panel.series.size();
      panel.series.push_back({name, {}});
    }
    return panel.series[index[name]];
  };
  for (const Result& r : results)
    series(r.variant + " " + r.condition + ": fused").points.push_back(
        {r.vio_noise_scale, r.fused.ate_rmse_m});
  for (const Result& r : results) {
    if (r.variant != results.front().variant) continue;
    series(r.condition + ": localization").points.push_back({r.vio_noise_scale, r.localization.ate_rmse_m});
    series(r.condition + ": localization / 2").points.push_back(
        {r.vio_noise_scale, r.localization.ate_rmse_m / 2});
  }
  char title[256];
  std::snprintf(title, sizeof(title),
                "rigloc-fusion-bench: VIO noise sweep, floors %g per metre, %g rad/s",
                flags.GetDouble("vio-floor-per-metre"), flags.GetDouble("vio-floor-per-second"));
  PlotChart(flags.GetString("plot"), title, "VIO white noise and bias walk, times the demo world's",
            /*log_x=*/true, {panel});
  std::printf("wrote %s.png and .svg\n", flags.GetString("plot").c_str());
}

int Run(int argc, char** argv) {
  Flags flags(
      "rigloc-fusion-bench [--work-dir DIR] [--workload NAME] [--speed X] [--frames N]\n"
      "Streams a workload's traversals (onenorth: the demo world) through sessions in-process; prints one table.");
  flags.AddString("workload", "onenorth", "the simulated world (rigloc-bench's workloads)");
  flags.AddBool("exposure-timing", true,
                "send the traversal's stated exposure timing (exposure_timing.txt) with its frames, "
                "where it has one");
  flags.AddString("work-dir", "out/bench", "cache for worlds and maps (shared with rigloc-bench)");
  flags.AddDouble("speed", 10, "replay speed, times real time (0 = each frame waits for its result)");
  flags.AddInt("frames", 0, "frames per condition (0 = all)");
  flags.AddString("conditions", "sunny,overcast", "comma-separated conditions");
  flags.AddString("variants", "fusion,no-scale,gps-prior,no-prior", "comma-separated variants");
  flags.AddInt("repeats", 1,
               "traversals per condition: with N > 1 each condition is also driven as NAME-2 .. NAME-N "
               "(new draws of its noise, GPS and VIO; a world cached as <workload>-xN, rigloc-bench's) "
               "and the fused poses' calibration is also summarized over all N");
  flags.AddString("window-blocks", "per-node",
                  "window rays as one Ceres block per node (per-node) or one per ray (per-ray)");
  flags.AddInt("rays-per-node", SlidingWindowOptions().max_observations_per_node,
               "ray factors kept per window node (evenly subsampled)");
  flags.AddString("oldest-node", "marginalize",
                  "a node leaving the window: marginalize (a prior on the next) or fix (the next held fixed)");
  flags.AddDouble("vio-floor-per-metre", SlidingWindowOptions().vio_sigma_translation_per_metre,
                  "VIO factor translation sigma floor, metres per metre travelled");
  flags.AddDouble("vio-floor-per-second", SlidingWindowOptions().vio_sigma_rotation_per_second,
                  "VIO factor rotation sigma floor, radians per second");
  flags.AddBool("translation-floor-in-covariance", SlidingWindowOptions().translation_floor_in_covariance,
                "the VIO translation floor also in the window's covariance and marginal prior, not only "
                "in its solve (SlidingWindowOptions::translation_floor_in_covariance)");
  flags.AddString("plot", "",
                  "with --vio-noise: write the fused and localization ATE against the noise factor "
                  "to PATH.png and PATH.svg");
  flags.AddString("json", "", "also write every printed row to this file as JSON (docs/BENCHMARKS.md)");
  flags.AddString("calibration-plot", "",
                  "write the share of fused poses within k times their stated 68 % bounds against "
                  "k (horizontal, heading) to PATH.png and PATH.svg (with --repeats, one curve per "
                  "condition and variant over all its traversals)");
  flags.AddString("vio-noise", "",
                  "comma-separated factors on the world's VIO white noise and yaw-bias walk; the "
                  "VIO is simulated again from the ground truth for each (empty = the world's own)");
  if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
    std::cout << flags.Help();
    return 0;
  }
  RIGLOC_CHECK_INPUT(flags.GetDouble("speed") >= 0, "flag --speed must be >= 0");
  RIGLOC_CHECK_INPUT(flags.GetInt("frames") >= 0, "flag --frames must be >= 0");
  RIGLOC_CHECK_INPUT(flags.GetString("window-blocks") == "per-node" ||
                         flags.GetString("window-blocks") == "per-ray",
                     "flag --window-blocks must be per-node or per-ray, got '",
                     flags.GetString("window-blocks"), "'");
  RIGLOC_CHECK_INPUT(flags.GetInt("rays-per-node") >= 3, "flag --rays-per-node must be >= 3, got ",
                     flags.GetInt("rays-per-node"));
  RIGLOC_CHECK_INPUT(flags.GetString("oldest-node") == "marginalize" ||
                         flags.GetString("oldest-node") == "fix",
                     "flag --oldest-node must be marginalize or fix, got '",
                     flags.GetString("oldest-node"), "'");
  SlidingWindowOptions window;
  window.marginalize_oldest = flags.GetString("oldest-node") == "marginalize";
  window.max_observations_per_node = static_cast<int>(flags.GetInt("rays-per-node"));
  window.one_block_per_node = flags.GetString("window-blocks") == "per-node";
  window.vio_sigma_translation_per_metre = flags.GetDouble("vio-floor-per-metre");
  window.vio_sigma_rotation_per_second = flags.GetDouble("vio-floor-per-second");
  window.translation_floor_in_covariance = flags.GetBool("translation-floor-in-covariance");
  {
    std::string error;
    RIGLOC_CHECK_INPUT(window.IsValid(&error), "flags --vio-floor-per-metre / --vio-floor-per-second: ",
                       error);
  }
  const std::vector<Variant> all_variants = {{"fusion", true, true, true},
                                             {"no-scale", false, true, true},
                                             {"gps-prior", true, false, true},
                                             {"no-prior", true, false, false},
                                             {"no-bias", true, true, true, false}};
  std::vector<Variant> variants;
  {
    std::stringstream names(flags.GetString("variants"));
    std::string name;
    while (std::getline(names, name, ',')) {
      const auto it = std::find_if(all_variants.begin(), all_variants.end(),
                                   [&](const Variant& v) { return v.name == name; });
      RIGLOC_CHECK_INPUT(it != all_variants.end(), "flag --variants: unknown variant '", name,
                         "' (fusion, no-scale, gps-prior, no-prior, no-bias)");
      variants.push_back(*it);
    }
  }
  RIGLOC_CHECK_INPUT(!variants.empty(), "flag --variants is empty");
  std::vector<std::optional<double>> vio_noise_scales;
  {
    std::stringstream items(flags.GetString("vio-noise"));
    std::string item;
    while (std::getline(items, item, ',')) {
      const double scale = ParseDouble(item, "flag --vio-noise");
      RIGLOC_CHECK_INPUT(scale >= 0 && scale <= 100, "flag --vio-noise: '", item,
                         "' is not a factor in [0, 100]");
      vio_noise_scales.push_back(scale);
    }
    if (vio_noise_scales.empty()) vio_noise_scales.push_back(std::nullopt);
  }
  RIGLOC_CHECK_INPUT(flags.GetString("plot").empty() || vio_noise_scales.front().has_value(),
                     "flag --plot needs a --vio-noise sweep");
  RIGLOC_CHECK_INPUT(flags.GetInt("repeats") >= 1 && flags.GetInt("repeats") <= 99,
                     "flag --repeats must be within 1-99 (traversals per condition), got ", flags.GetInt("repeats"));
  const int repeats = static_cast<int>(flags.GetInt("repeats"));
  const Workload workload = MakeWorkload(flags.GetString("workload"), repeats);
  {
    std::stringstream names(flags.GetString("conditions"));
    std::string name;
    const std::vector<std::string> own = MakeWorkload(workload.name).sim.conditions;
    while (std::getline(names, name, ','))
      RIGLOC_CHECK_INPUT(std::find(own.begin(), own.end(), name) != own.end(),
                         "flag --conditions: unknown condition '", name, "' for workload ", workload.name);
  }
  const std::string dir = WorkloadDir(flags.GetString("work-dir"), workload.name, repeats);
  Prepare(workload, dir);
  const MapStore maps(ServedMap::Load(dir + "/map.rlm", LocalizerOptions(), 1));
  std::vector<Result> results;
  std::stringstream conditions(flags.GetString("conditions"));
  std::string condition;
  while (std::getline(conditions, condition, ','))
    for (int k = 1; k <= repeats; ++k) {
      const std::string traversal = k == 1 ? condition : condition + "-" + std::to_string(k);
      for (const auto& vio_noise_scale : vio_noise_scales)
        for (const Variant& variant : variants)
          results.push_back(RunSession(maps, variant, dir + "/world/queries/" + traversal, traversal,
                                       flags.GetDouble("speed"), flags.GetInt("frames"), window,
                                       workload.sim, vio_noise_scale, flags.GetBool("exposure-timing")));
    }
  std::printf("\n%-10s %-9s %5s | %8s %8s %8s %8s | %8s %8s %8s | %6s %7s %8s | %7s %7s | %7s %7s\n",
              "variant", "cond", "vio", "fusedATE", "1st1/4", "last1/4", "RPE_t", "locATE", "bound", "vioATE",
              "loc%", "loc_ms", "compars", "solve50", "solve99", "vio50", "vio99");
  for (const Result& r : results)
    std::printf(
        "%-10s %-9s %5s | %8.3f %8.3f %8.3f %8.3f | %8.3f %8.3f %8.2f | %6.1f %7.2f %8.0f | %7.2f %7.2f | "
        "%7.3f %7.3f\n",
        r.variant.c_str(), r.condition.c_str(), r.vio_noise.c_str(), r.fused.ate_rmse_m, r.fused.ate_first_quarter_m,
        r.fused.ate_last_quarter_m, r.fused.rpe_translation_rmse_m, r.localization.ate_rmse_m,
        r.fusion_bound_m, r.vio.ate_rmse_m, r.localized_percent, Percentile(r.localization_ms, 0.5),
        Percentile(r.comparisons, 0.5), Percentile(r.solve_ms, 0.5), Percentile(r.solve_ms, 0.99),
        r.stats.vio_update_ms_median(), r.stats.vio_update_ms_p99());
  std::printf(
      "ATE: horizontal RMSE [m] vs camera-rate ground truth (fused: every VIO update; loc: localized "
      "frames; vio: VIO alone from the true start); bound: the best causal fusion's ATE for this "
      "VIO white noise and locATE (CausalFusionAteBound); RPE over 1 s; solve: window optimization [ms]; "
      "vio: server-side time per VIO update [ms] (p50, p99); vio (3rd column): the world's own VIO "
      "(file) or its noise scaled by the factor\n");
  std::printf("\nUncertainty of the camera-rate poses (FusedPose.covariance) against the truth: shares "
              "of true errors within the stated 68 %% bounds (calibrated: 60-76 %%), NEES mean "
              "(calibrated: 6) and median (5.35), the median stated horizontal radius, the NEES means of "
              "the rotation and the translation alone (rot, trans; calibrated: 3); gate: "
              "median Mahalanobis distance of the accepted localizations\n");
  for (const Result& r : results) {
    const std::string name = r.variant + " " + r.condition + " " + r.vio_noise;
    std::printf("  %s", FormatCalibration(name + " fused", SummarizeCalibration(r.fused_calibration)).c_str());
    if (!r.gps_calibration.empty())
      std::printf("  %s", FormatCalibration(name + " gps", SummarizeCalibration(r.gps_calibration)).c_str());
    if (!r.gate_distances.empty())
      std::printf("  %-28s gate distance median %.2f p90 %.2f (threshold %.2f)\n", (name + " gate").c_str(),
                  Percentile(r.gate_distances, 0.5), Percentile(r.gate_distances, 0.9),
                  std::sqrt(PoseFusionOptions().gate_chi_square));
  }
  // Over all traversals of each condition.
  std::vector<std::pair<std::string, std::vector<CalibrationSample>>> pooled;
  if (repeats > 1) {
    for (const Result& r : results) {
      const std::string name = r.variant + " " + RepeatedCondition(r.condition) + " x" + std::to_string(repeats) +
                               " " + r.vio_noise;
      auto it = std::find_if(pooled.begin(), pooled.end(), [&](const auto& p) { return p.first == name; });
      if (it == pooled.end()) it = pooled.insert(pooled.end(), {name, {}});
      it->second.insert(it->second.end(), r.fused_calibration.begin(), r.fused_calibration.end());
    }
    std::printf("over the %d traversals of each condition:\n", repeats);
    for (const auto& [name, samples] : pooled)
      std::printf("  %s", FormatCalibration(name + " fused", SummarizeCalibration(samples)).c_str());
  }
  if (!flags.GetString("json").empty()) {
    JsonRows json;
    for (const auto& [name, samples] : pooled) {
      const CalibrationSummary calibration = SummarizeCalibration(samples);
      json.Row("fusion_calibration");
      json.Add("name", name);
      json.Add("poses", static_cast<double>(calibration.poses));
      json.Add("within_horizontal68_pct", calibration.within_horizontal_pct);
      json.Add("within_heading68_pct", calibration.within_heading_pct);
      json.Add("nees_mean", calibration.nees_mean);
      json.Add("effective_poses", std::min({calibration.effective_horizontal, calibration.effective_heading,
                                            calibration.effective_nees}));
    }
    for (const Result& r : results) {
      json.Row("fusion");
      json.Add("variant", r.variant);
      json.Add("condition", r.condition);
      json.Add("vio_noise", r.vio_noise);
      json.Add("fused_ate_m", r.fused.ate_rmse_m);
      json.Add("fused_ate_first_quarter_m", r.fused.ate_first_quarter_m);
      json.Add("fused_ate_last_quarter_m", r.fused.ate_last_quarter_m);
      json.Add("fused_rpe_translation_m", r.fused.rpe_translation_rmse_m);
      json.Add("localization_ate_m", r.localization.ate_rmse_m);
      json.Add("fusion_bound_m", r.fusion_bound_m);
      json.Add("vio_ate_m", r.vio.ate_rmse_m);
      json.Add("localized_pct", r.localized_percent);
      json.Add("localization_med_ms", Percentile(r.localization_ms, 0.5));
      json.Add("comparisons_med", Percentile(r.comparisons, 0.5));
      json.Add("solve_med_ms", Percentile(r.solve_ms, 0.5));
      json.Add("solve_p99_ms", Percentile(r.solve_ms, 0.99));
      json.Add("vio_update_med_ms", r.stats.vio_update_ms_median());
      json.Add("vio_update_p99_ms", r.stats.vio_update_ms_p99());
      const CalibrationSummary calibration = SummarizeCalibration(r.fused_calibration);
      json.Add("within_horizontal68_pct", calibration.poses ? calibration.within_horizontal_pct : NAN);
      json.Add("within_heading68_pct", calibration.poses ? calibration.within_heading_pct : NAN);
      json.Add("nees_mean", calibration.poses ? calibration.nees_mean : NAN);
      json.Add("nees_rotation_mean", calibration.poses ? calibration.nees_rotation_mean : NAN);
      json.Add("nees_translation_mean", calibration.poses ? calibration.nees_translation_mean : NAN);
      json.Add("gate_distance_med", r.gate_distances.empty() ? NAN : Percentile(r.gate_distances, 0.5));
    }
    json.Write(flags.GetString("json"));
    std::printf("wrote %s\n", flags.GetString("json").c_str());
  }
  if (!flags.GetString("calibration-plot").empty()) {
    // Over several traversals, one curve per condition and variant (all its traversals).
    std::vector<std::pair<std::string, std::vector<CalibrationSample>>> sets = pooled;
    if (repeats == 1)
      for (const Result& r : results) sets.push_back({r.variant + " " + r.condition, r.fused_calibration});
    PlotCalibration(flags.GetString("calibration-plot"), "rigloc-fusion-bench: fused pose uncertainty", sets);
    std::printf("wrote %s.png and .svg\n", flags.GetString("calibration-plot").c_str());
  }
  if (!flags.GetString("plot").empty()) PlotSweep(flags, results);
  return 0;
}

}  // namespace
}  // namespace rigloc

int main(int argc, char** argv) {
  rigloc::KeepFreedMemoryForReuse();  // before any thread starts (core/util/allocator.h)
  rigloc::LogToStderr();
  return rigloc::RunReportingInputErrors("rigloc-fusion-bench", [&] { return rigloc::Run(argc, argv); });
}

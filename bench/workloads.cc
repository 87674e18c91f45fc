#include "bench/workloads.h"

#include <spdlog/spdlog.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/map/map_file.h"
#include "core/util/error.h"

namespace rigloc {
namespace fs = std::filesystem;
namespace {

std::string Stamp(const Workload& w) {
  std::ostringstream out;
  out << "v12 " << static_cast<int>(w.map.assignment) << " " << w.sim.clutter_scale << ' ' << w.sim.seed << ' ' << w.sim.loop_length << ' ' << w.sim.rig_layout << ' '
      << w.sim.facade_density << ' ' << w.sim.ground_density << ' ' << w.sim.map_frame_spacing
      << ' ' << w.sim.map_detect_probability << ' ' << w.sim.max_features_per_camera << ' '
      << w.map.num_words << ' ' << w.map.max_descriptors_per_point << ' ' << w.sim.map_points
      << ' ' << w.sim.map_segment_length << ' ' << w.sim.query_frame_spacing << ' '
      << w.sim.camera_model << ' ' << w.sim.camera_trigger_offset_s;
  // Each condition by its parameters, so that changing one rebuilds the cached world.
  for (const auto& name : w.sim.conditions) {
    const ConditionOptions c = ConditionByName(name);
    out << ' ' << c.name << ':' << c.descriptor_noise << ',' << c.view_noise << ','
        << c.detect_probability << ',' << c.clutter_ratio << ',' << c.keypoint_noise_px << ','
        << c.lane_offset << ',' << c.appearance_gain_sigma << ',' << c.exposure_delay_sigma_s;
  }
  return out.str();
}

Workload OwnWorkload(const std::string& name);

}  // namespace

Workload MakeWorkload(const std::string& name, int repeats) {
  RIGLOC_CHECK_INPUT(repeats >= 1 && repeats <= 99, "repeats = ", repeats,
                     ". Violated constraint: 1 <= repeats <= 99 (traversals per condition)");
  Workload workload = OwnWorkload(name);
  const std::vector<std::string> own = workload.sim.conditions;
  for (int k = 2; k <= repeats; ++k)
    for (const auto& condition : own) workload.sim.conditions.push_back(condition + "-" + std::to_string(k));
  return workload;
}

std::string WorkloadDir(const std::string& work_dir, const std::string& name, int repeats) {
  return work_dir + "/" + name + (repeats > 1 ? "-x" + std::to_string(repeats) : "");
}


namespace {

// The workload with its own conditions, one traversal each.
Workload OwnWorkload(const std::string& name) {
  Workload workload;
  workload.name = name;
  if (name == "onenorth") {
    workload.sim.conditions = {"sunny", "overcast"};
    workload.map.num_words = 2048;
  } else if (name == "onenorth-dense") {
    // The demo world's loop and rig with four times the mapped structure, so that a camera
    // sees about the ~600 features the Active Search issue names (the demo world's cap).
    // dusk (issue 20): its hard condition, calibrated like robotcar's night.
    workload.sim.conditions = {"sunny", "overcast", "dusk"};
    workload.sim.facade_density = 2.4;
    workload.sim.ground_density = 0.6;
    workload.map.num_words = 2048;
  } else if (name == "robotcar") {
    workload.sim.rig_layout = "left-rear-right";
    workload.sim.loop_length = 600;
    workload.sim.facade_density = 10;
    workload.sim.clutter_scale = 3;
    workload.sim.ground_density = 1.0;
    workload.sim.map_frame_spacing = 2.0;
    workload.sim.map_detect_probability = 0.5;
    workload.sim.max_features_per_camera = 4000;
    // night (issue 20): the hard condition, calibrated so that active-search-gc lands near the
    // paper's RobotCar day figures (docs/SIMULATION.md).
    workload.sim.conditions = {"overcast", "night"};
    workload.map.num_words = 8192;
    workload.map.max_descriptors_per_point = 8;
  } else if (name == "carrig" || name == "carrig-unsynced") {
    // A car with six cameras around its body and a sparse map from two earlier rig frames
    // 10 m apart (issue 23's real rig: ~1,000 map points), the map points triangulated from
    // the mapping keypoints; queries every 0.5 m along the mapped stretch, 3 m to the side.
    workload.sim.rig_layout = "car6";
    workload.sim.map_points = "triangulate";
    workload.sim.map_segment_length = 10;
    workload.sim.map_frame_spacing = 10;
    workload.sim.query_frame_spacing = 0.5;
    workload.sim.facade_density = 1.5;
    workload.sim.ground_density = 0.3;
    workload.sim.map_detect_probability = 0.8;
    workload.sim.conditions = {"sunny"};
    workload.map.num_words = 0;  // sized to the map
    // carrig-unsynced: the cameras expose one after the other, 5 ms apart (5 cm at 10 m/s).
    if (name == "carrig-unsynced") workload.sim.camera_trigger_offset_s = 0.005;
  } else {
    ThrowInputError("workload '", name, "' is unknown (onenorth, onenorth-dense, robotcar, carrig, carrig-unsynced)");
  }
  return workload;
}

}  // namespace

// Simulates and maps the workload unless the cache in `dir` matches.
void Prepare(const Workload& workload, const std::string& dir) {
  const std::string stamp_path = dir + "/stamp.txt";
  std::string stamp;
  if (fs::exists(stamp_path)) std::getline(std::ifstream(stamp_path), stamp);
  if (stamp == Stamp(workload) && fs::exists(dir + "/map.rlm")) {
    spdlog::info("{}: using cached world and map in {}", workload.name, dir);
    return;
  }
  fs::remove_all(dir);
  fs::create_directories(dir);
  spdlog::info("{}: simulating the world", workload.name);
  const SimWorld world = SimulateWorld(workload.sim);
  WriteWorld(world, dir + "/world", false);
  spdlog::info("{}: building the map", workload.name);
  const Map map = BuildMap(dir + "/world/map/sparse", dir + "/world/map/database.db", workload.map);
  WriteMapFile(dir + "/map.rlm", map);
  std::ofstream(stamp_path) << Stamp(workload) << "\n";
}

}  // namespace rigloc

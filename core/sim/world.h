// Seeded, deterministic synthetic driving world (docs/SIMULATION.md): a road loop lined with
// building facades, poles and ground texture; SIFT-like descriptors drawn from a clustered
// distribution with repeated structure; a 4-camera rig; a mapping traversal written as a COLMAP
// model + database.db; query traversals under named conditions with ground truth, GPS priors and
// drifting 30 Hz VIO.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "core/geometry/rig.h"
#include "core/io/colmap_model.h"
#include "core/io/query_format.h"
#include "core/io/tum.h"
#include "core/sim/city.h"
#include "core/types/features.h"

namespace rigloc {

struct ConditionOptions {
  std::string name;
  double descriptor_noise = 4;    // per-dimension sigma of an observation (uint8 units)
  double view_noise = 8;          // added sigma per radian of viewpoint change
  double detect_probability = 0.9;  // of a visible map point, at close range
  double clutter_ratio = 0.1;     // unmapped features per detected map feature
  double keypoint_noise_px = 0.7;
  int max_features_per_camera = 600;
  double lane_offset = 1.5;       // metres left of the centre line (mapping drives at -1.5)
  // Appearance change between the map and this condition (night lighting): every descriptor
  // of the condition, of map points and clutter alike, has its components multiplied by one
  // per-dimension gain exp(N(0, sigma)) drawn once for the condition, and is scaled back to its
  // L2 norm. 0: no change. Unlike per-observation noise, it moves all descriptors the same
  // way, so words change and distances to the map grow for every candidate alike.
  double appearance_gain_sigma = 0;
  // Long exposures (night): a frame's features are where the rig was in the middle of its
  // exposure, |N(0, sigma)| seconds after the frame's timestamp (drawn per frame, the same for
  // all its cameras), while the ground truth is at the timestamp. 0: instantaneous exposures.
  double exposure_delay_sigma_s = 0;
};

ConditionOptions SunnyCondition();
ConditionOptions OvercastCondition();
// Fewer and noisier features, much clutter, an appearance change (docs/SIMULATION.md).
ConditionOptions NightCondition();
// The dense One North loop's hard condition: night's kinds of change, milder (docs/SIMULATION.md).
ConditionOptions DuskCondition();
// "sunny", "overcast", "night", "dusk", or one of them with "-K" (K = 2..99): the K-th
// traversal under that condition ("night-2"), the same kinds of change drawn anew (its start,
// noise, clutter, GPS, VIO, exposure delays and appearance gains), so that a condition's
// statistics can be measured over more frames than one traversal has. Throws InputError for
// another name.
ConditionOptions ConditionByName(const std::string& name);

// The condition a traversal name repeats: "night-3" -> "night" (the NAME-K form, K = 2..99,
// whatever NAME is); any other name unchanged.
std::string RepeatedCondition(const std::string& name);

// What the cameras of a condition state about their exposures (written as the traversal's
// exposure_timing.txt): the mean and standard deviation of |N(0, exposure_delay_sigma_s)|,
// sigma sqrt(2 / pi) and sigma sqrt(1 - 2 / pi); not stated without long exposures.
ExposureTiming StatedExposureTiming(const ConditionOptions& condition);

struct SimOptions {
  uint64_t seed = 42;
  double loop_length = 1000;
  double corner_radius = 30;
  double facade_offset = 11;     // facades at +-offset from the centre line
  double facade_density = 0.6;   // points per m^2 of facade
  double ground_density = 0.15;  // points per m^2 of road
  double road_half_width = 7;
  double pole_spacing = 25;
  int appearance_clusters = 300;
  double zipf_exponent = 0.9;
  double point_descriptor_spread = 16;  // sigma of a point around its cluster centre
  double repeated_fraction = 0.1;       // points that copy another point's appearance
  std::string camera_model = "PINHOLE";  // or OPENCV_FISHEYE
  // "front-left-rear-right" (One North-like), "left-rear-right" (RobotCar-like) or "car6" (six
  // cameras around a 4.5 x 1.8 m car body, 60 deg apart, facing front, front-left, rear-left,
  // rear, rear-right, front-right).
  std::string rig_layout = "front-left-rear-right";
  int image_width = 640;
  int image_height = 480;
  double focal_length = 320;
  double max_range = 60;
  double max_view_angle_deg = 80;  // between a point's normal and the ray to the camera
  double map_frame_spacing = 1.0;  // metres
  double map_detect_probability = 0.7;
  double map_point_noise = 0.02;   // metres, triangulation error of map points
  // How map points get their positions: "noise" (the true position plus isotropic
  // map_point_noise) or "triangulate" (triangulated from the mapping images' noisy keypoints
  // with the known poses, as COLMAP's point_triangulator would: errors along the viewing rays,
  // largest for points seen along the direction of travel).
  std::string map_points = "noise";
  // Metres of road mapped, from the start of the loop (0: the whole loop). With a segment the
  // query traversals drive along it only (from its start, for its length), e.g. a map of two
  // rig frames 10 m apart (map_segment_length 10, map_frame_spacing 10) as a car rig's map
  // "from two earlier timestamps".
  double map_segment_length = 0;
  // A city instead of a loop (docs/SIMULATION.md, "City"): city_blocks_x x city_blocks_y blocks
  // (even counts; 0 x 0: the loop of loop_length) of city_block_size metres, buildings along
  // every street, the mapping traversal and each query traversal on a route covering all streets.
  int city_blocks_x = 0;
  int city_blocks_y = 0;
  double city_block_size = 150;
  // Metres each query traversal drives from its random start on the loop or route (0: all of it).
  double query_length = 0;
  // Unsynchronized cameras: in query frames, camera c exposes at the frame's timestamp plus
  // c x camera_trigger_offset_s (the rig moves meanwhile). 0: synchronized.
  double camera_trigger_offset_s = 0;
  double speed = 10;               // m/s
  double query_frame_spacing = 10;  // metres between localization frames
  double vio_rate = 30;            // Hz
  double vio_translation_noise = 0.005;  // metres per step
  double vio_rotation_noise = 2e-4;      // radians per step
  double vio_yaw_bias_walk = 2e-6;       // radians per step^2 (bias random walk)
  double vio_scale_error = 0.01;
  double gps_sigma_position = 10;        // metres, along the offset's uniform direction (a fix
                                         // states sigma / sqrt(2) per axis)
  double gps_sigma_heading_deg = 5;
  std::vector<std::string> conditions = {"sunny", "overcast"};
  int max_features_per_camera = 600;  // cap on query features per camera (all conditions)
  double clutter_scale = 1.0;         // multiplies every condition's unmapped clutter
  int num_threads = 2;
  // Geodetic origin of the world frame (ENU), degrees and metres (One North, Singapore).
  double origin_latitude_deg = 1.2995;
  double origin_longitude_deg = 103.7872;
  double origin_altitude_m = 15;

  // Throws InputError naming the option and the rule it broke.
  void Check() const;
};

RigCalibration MakeRig(const SimOptions& options);

struct SimPoint {
  Eigen::Vector3d position;
  Eigen::Vector3d normal;
  std::array<uint8_t, kDescriptorDim> descriptor;
};

struct QuerySet {
  ConditionOptions condition;
  QueryTraversal traversal;
  std::vector<StampedPose> ground_truth;      // at frame timestamps
  std::vector<StampedPose> ground_truth_vio;  // at every VIO timestamp (camera rate)
  // With long exposures: stamped with each frame's timestamp, the pose where its first camera's
  // features were taken (the timestamp plus that frame's exposure delay); empty otherwise.
  std::vector<StampedPose> ground_truth_at_exposure;
};

struct SimWorld {
  SimOptions options;
  std::optional<CityGrid> city;  // with city_blocks_x > 0
  RigCalibration rig;
  std::vector<SimPoint> points;
  ColmapModel model;
  std::vector<std::pair<std::string, FeatureSet>> database_images;  // name -> features
  std::vector<QuerySet> queries;
};

// Receives each mapping image's name, rig camera and features as they are simulated (on the
// calling thread, in chunks of frames, each chunk's images in reverse order). With a sink the
// world keeps no database_images and the images' descriptors are dropped after the call.
using MappingSink = std::function<void(const std::string& name, size_t camera_index, const FeatureSet& features)>;

// `sink`: where the mapping images' features go (e.g. straight into a database, so that a city's
// features are never all held); none: into SimWorld::database_images.
SimWorld SimulateWorld(const SimOptions& options, const MappingSink& sink = nullptr);

// The VIO error model of SimulateWorld, on its own: for each pair of consecutive ground-truth
// poses (world_from_rig, camera rate) a relative motion with white translation and rotation
// noise, the scale error and a yaw-rate bias random walk of `options`, drawn from `rng` in a
// fixed order (so a given seed gives the same motions). The motions carry the white noise as
// their sigmas. Used by the world and by rigloc-fusion-bench's noise sweep.
std::vector<VioMotion> SimulateVio(const std::vector<StampedPose>& ground_truth,
                                   const SimOptions& options, std::mt19937_64& rng);

// Writes <folder>/map/{sparse/,database.db} and <folder>/queries/<condition>/... The database
// from world.database_images unless write_database is false (a sink wrote it).
void WriteWorld(const SimWorld& world, const std::string& folder, bool text_model, bool write_database = true);

}  // namespace rigloc

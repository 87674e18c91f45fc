#include "core/sim/world.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <optional>
#include <random>
#include <unordered_map>

#include "core/io/binary_io.h"
#include "core/io/colmap_database.h"
#include "core/sim/road.h"
#include "core/util/error.h"
#include "core/util/parallel.h"
#include "core/util/progress.h"
#include "core/types/features.h"

namespace rigloc {
namespace {

constexpr double kRigHeight = 1.6;
constexpr double kMapLane = -1.5;
constexpr double kCityTurnRadius = 9;  // metres, a car turning at an intersection

uint64_t Mix(uint64_t seed, uint64_t a, uint64_t b = 0) {
  uint64_t x = seed ^ (a * 0x9E3779B97F4A7C15ull) ^ (b * 0xC2B2AE3D27D4EB4Full);
  x ^= x >> 31;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 27;
  return x;
}

// Spatial hash of points on the xy plane for visibility queries.
class PointGrid {
 public:
  PointGrid(const std::vector<SimPoint>& points, double cell) : cell_(cell) {
    for (size_t i = 0; i < points.size(); ++i)
      cells_[Key(points[i].position.x(), points[i].position.y())].push_back(
          static_cast<uint32_t>(i));
  }
  template <typename F>
  void ForEachNear(const Eigen::Vector3d& center, double radius, F&& f) const {
    const long x0 = Cell(center.x() - radius), x1 = Cell(center.x() + radius);
    const long y0 = Cell(center.y() - radius), y1 = Cell(center.y() + radius);
    for (long x = x0; x <= x1; ++x)
      for (long y = y0; y <= y1; ++y) {
        const auto it = cells_.find(Pack(x, y));
        if (it == cells_.end()) continue;
        for (uint32_t i : it->second) f(i);
      }
  }

 private:
  long Cell(double v) const { return static_cast<long>(std::floor(v / cell_)); }
  static uint64_t Pack(long x, long y) {
    return (static_cast<uint64_t>(static_cast<uint32_t>(x)) << 32) | static_cast<uint32_t>(y);
  }
  uint64_t Key(double x, double y) const { return Pack(Cell(x), Cell(y)); }
  double cell_;
  std::unordered_map<uint64_t, std::vector<uint32_t>> cells_;
};

std::array<uint8_t, kDescriptorDim> Perturb(const std::array<uint8_t, kDescriptorDim>& descriptor, double sigma,
                                 std::mt19937_64& rng) {
  std::normal_distribution<double> noise(0, sigma);
  std::array<uint8_t, kDescriptorDim> out;
  for (int k = 0; k < kDescriptorDim; ++k)
    out[k] = static_cast<uint8_t>(std::clamp(descriptor[k] + noise(rng), 0.0, 255.0) + 0.5);
  return out;
}

// Rig pose on the road at arc length s, with lateral offset and yaw wobble.
Rigid3d WorldFromRigAt(const RoadLoop& road, double s, double lateral, double yaw_offset,
                       double height) {
  const Eigen::Vector2d p = road.Position(s) + lateral * road.LeftNormal(s);
  return Rigid3d(YawRotation(road.Heading(s) + yaw_offset), Eigen::Vector3d(p.x(), p.y(), height));
}

struct Observation {
  uint32_t point;
  Eigen::Vector2d pixel;
  double view_angle;  // between the point normal and the ray to the camera
  double distance;    // metres
};

std::vector<Observation> VisiblePoints(const SimWorld& world, const PointGrid& grid,
                                       const Rigid3d& world_from_rig, size_t camera_index) {
  const auto& options = world.options;
  const auto& rig_camera = world.rig.cameras[camera_index];
  const Rigid3d cam_from_world = rig_camera.cam_from_rig * world_from_rig.Inverse();
  const Eigen::Vector3d camera_in_world = cam_from_world.Inverse().translation;
  const double cos_max_view = std::cos(options.max_view_angle_deg * M_PI / 180);
  std::vector<Observation> observations;
  grid.ForEachNear(camera_in_world, options.max_range, [&](uint32_t i) {
    const SimPoint& point = world.points[i];
    const Eigen::Vector3d to_camera = camera_in_world - point.position;
    const double distance = to_camera.norm();
    if (distance > options.max_range || distance < 0.5) return;
    const double cos_view = point.normal.dot(to_camera) / distance;
    if (cos_view < cos_max_view) return;
    const auto pixel = rig_camera.camera.ImgFromCam(cam_from_world * point.position);
    if (!pixel || !rig_camera.camera.IsInImage(*pixel)) return;
    if (world.city && world.city->Occluded(camera_in_world.head<2>(), point.position.head<2>())) return;
    observations.push_back({i, *pixel, std::acos(std::min(1.0, cos_view)), distance});
  });
  return observations;
}

// Features of one camera: detected map points (with noise) plus unmapped clutter.
struct CameraFeatures {
  FeatureSet features;
  std::vector<int64_t> point_of_feature;  // -1 for clutter
};

// The condition's appearance change (ConditionOptions::appearance_gain_sigma): one gain per
// descriptor dimension, the same for every feature of the condition.
using AppearanceGains = std::array<double, kDescriptorDim>;

AppearanceGains MakeAppearanceGains(const ConditionOptions& condition, uint64_t seed) {
  AppearanceGains gains;
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> normal(0, 1);
  for (double& gain : gains) gain = std::exp(condition.appearance_gain_sigma * normal(rng));
  return gains;
}

std::array<uint8_t, kDescriptorDim> ChangeAppearance(const std::array<uint8_t, kDescriptorDim>& descriptor,
                                                     const AppearanceGains& gains) {
  double before = 0, after = 0;
  std::array<double, kDescriptorDim> scaled;
  for (int k = 0; k < kDescriptorDim; ++k) {
    scaled[k] = descriptor[k] * gains[k];
    before += static_cast<double>(descriptor[k]) * descriptor[k];
    after += scaled[k] * scaled[k];
  }
  const double scale = after > 0 ? std::sqrt(before / after) : 1.0;
  std::array<uint8_t, kDescriptorDim> out;
  for (int k = 0; k < kDescriptorDim; ++k)
    out[k] = static_cast<uint8_t>(std::clamp(scaled[k] * scale, 0.0, 255.0) + 0.5);
  return out;
}

CameraFeatures DetectFeatures(const SimWorld& world, const std::vector<Observation>& visible,
                              const ConditionOptions& condition, double detect_probability,
                              const std::vector<std::array<uint8_t, kDescriptorDim>>& centers,
                              const Camera& camera, std::mt19937_64& rng,
                              const AppearanceGains* gains = nullptr) {
  std::uniform_real_distribution<double> uniform(0, 1);
  std::normal_distribution<double> pixel_noise(0, condition.keypoint_noise_px);
  CameraFeatures out;
  auto add = [&](const Eigen::Vector2d& pixel, const std::array<uint8_t, kDescriptorDim>& descriptor,
                 int64_t point) {
    out.features.keypoints.push_back(static_cast<float>(pixel.x()));
    out.features.keypoints.push_back(static_cast<float>(pixel.y()));
    out.features.descriptors.insert(out.features.descriptors.end(), descriptor.begin(),
                                    descriptor.end());
    out.point_of_feature.push_back(point);
  };
  size_t detected = 0;
  for (const auto& obs : visible) {
    const SimPoint& point = world.points[obs.point];
    // Far points are smaller in the image and detected less often.
    const double range_factor = std::min(1.0, 20.0 / std::max(obs.distance, 1e-3));
    if (uniform(rng) > detect_probability * range_factor) continue;
    Eigen::Vector2d pixel = obs.pixel + Eigen::Vector2d(pixel_noise(rng), pixel_noise(rng));
    if (!camera.IsInImage(pixel)) continue;
    const double sigma = condition.descriptor_noise + condition.view_noise * obs.view_angle;
    add(pixel,
        Perturb(gains ? ChangeAppearance(point.descriptor, *gains) : point.descriptor, sigma, rng),
        obs.point);
    ++detected;
  }
  const size_t clutter = static_cast<size_t>(condition.clutter_ratio * detected + 0.5);
  std::uniform_int_distribution<size_t> pick_center(0, centers.size() - 1);
  for (size_t i = 0; i < clutter; ++i) {
    const Eigen::Vector2d pixel(uniform(rng) * camera.width, uniform(rng) * camera.height);
    const auto& center = centers[pick_center(rng)];
    add(pixel,
        Perturb(gains ? ChangeAppearance(center, *gains) : center,
                world.options.point_descriptor_spread, rng),
        -1);
  }
  // Keep at most max_features_per_camera, chosen at random.
  const size_t n = out.point_of_feature.size();
  const size_t keep = std::min<size_t>(n, condition.max_features_per_camera);
  if (keep < n) {
    std::vector<size_t> order(n);
    for (size_t i = 0; i < n; ++i) order[i] = i;
    std::shuffle(order.begin(), order.end(), rng);
    order.resize(keep);
    std::sort(order.begin(), order.end());
    CameraFeatures kept;
    for (size_t i : order) {
      kept.features.keypoints.push_back(out.features.keypoints[2 * i]);
      kept.features.keypoints.push_back(out.features.keypoints[2 * i + 1]);
      kept.features.descriptors.insert(kept.features.descriptors.end(),
                                       out.features.descriptors.begin() + i * kDescriptorDim,
                                       out.features.descriptors.begin() + (i + 1) * kDescriptorDim);
      kept.point_of_feature.push_back(out.point_of_feature[i]);
    }
    return kept;
  }
  return out;
}

std::vector<std::array<uint8_t, kDescriptorDim>> MakeAppearanceCenters(const SimOptions& options,
                                                            std::mt19937_64& rng) {
  // SIFT-like: non-negative, heavy-tailed components, L2 norm ~512, clipped to 255.
  std::lognormal_distribution<double> component(0, 0.9);
  std::vector<std::array<uint8_t, kDescriptorDim>> centers(options.appearance_clusters);
  for (auto& center : centers) {
    double values[kDescriptorDim], norm = 0;
    for (double& v : values) {
      v = component(rng);
      norm += v * v;
    }
    norm = std::sqrt(norm);
    for (int k = 0; k < kDescriptorDim; ++k)
      center[k] = static_cast<uint8_t>(std::min(255.0, 512 * values[k] / norm));
  }
  return centers;
}

// A straight street from `from` towards `direction` (unit), parameterized by arc length as
// RoadLoop is.
struct StraightStreet {
  Eigen::Vector2d from, direction;
  Eigen::Vector2d Position(double u) const { return from + u * direction; }
  Eigen::Vector2d LeftNormal(double) const { return {-direction.y(), direction.x()}; }
};

// Where along a street (arc length) its buildings, poles and ground texture are.
struct StreetExtent {
  double facades_begin, facades_end;
  double poles_begin, poles_end;
  double ground_begin, ground_end;
};

// Points of one street: per side (left, then right) its facades (buildings of random length and
// height with gaps between them) and the poles along its kerb, then the texture of its surface.
template <typename Street, typename AddPoint>
void GenerateStreetPoints(const SimOptions& options, const Street& road, const StreetExtent& extent,
                          AddPoint&& add_point, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> uniform(0, 1);
  std::normal_distribution<double> normal(0, 1);
  for (int side : {+1, -1}) {
    double s = extent.facades_begin;
    while (s < extent.facades_end) {
      const double building = 8 + 27 * uniform(rng);
      const double height = 6 + 16 * uniform(rng);
      const double end = std::min(extent.facades_end, s + building);
      const double area = (end - s) * height;
      std::poisson_distribution<int> count(options.facade_density * area);
      const int n = count(rng);
      for (int i = 0; i < n; ++i) {
        const double u = s + (end - s) * uniform(rng);
        const double lateral = side * (options.facade_offset + 0.2 * normal(rng));
        const Eigen::Vector2d xy = road.Position(u) + lateral * road.LeftNormal(u);
        const Eigen::Vector2d inward = -side * road.LeftNormal(u);
        add_point({xy.x(), xy.y(), 0.3 + (height - 0.3) * uniform(rng)},
                  {inward.x(), inward.y(), 0});
      }
      s = end + 6 * uniform(rng);
    }
    for (double u = extent.poles_begin + options.pole_spacing * uniform(rng); u < extent.poles_end;
         u += options.pole_spacing) {
      const Eigen::Vector2d base =
          road.Position(u) + side * (options.road_half_width + 0.5) * road.LeftNormal(u);
      const Eigen::Vector2d inward = -side * road.LeftNormal(u);
      for (int i = 0; i < 10; ++i)
        add_point({base.x(), base.y(), 0.5 + 5.5 * uniform(rng)}, {inward.x(), inward.y(), 0});
    }
  }
  const double ground_length = extent.ground_end - extent.ground_begin;
  std::poisson_distribution<int> ground_count(options.ground_density * ground_length * 2 *
                                              options.road_half_width);
  const int n_ground = ground_count(rng);
  for (int i = 0; i < n_ground; ++i) {
    const double u = extent.ground_begin + ground_length * uniform(rng);
    const double lateral = options.road_half_width * (2 * uniform(rng) - 1);
    const Eigen::Vector2d xy = road.Position(u) + lateral * road.LeftNormal(u);
    add_point({xy.x(), xy.y(), 0.0}, Eigen::Vector3d::UnitZ());
  }
}

// The world's points: along the loop, or along every street of the city (a street's buildings
// end where the cross street's begin; north-south streets leave the intersections' ground to the
// east-west ones).
void GeneratePoints(SimWorld* world, const RoadLoop& road,
                    const std::vector<std::array<uint8_t, kDescriptorDim>>& centers, std::mt19937_64& rng) {
  const auto& options = world->options;
  std::uniform_real_distribution<double> uniform(0, 1);
  // Zipf-distributed appearance clusters make vocabulary lists unbalanced, as with real SIFT.
  std::vector<double> weights(centers.size());
  for (size_t c = 0; c < centers.size(); ++c)
    weights[c] = std::pow(static_cast<double>(c + 1), -options.zipf_exponent);
  std::discrete_distribution<size_t> pick_cluster(weights.begin(), weights.end());
  auto add_point = [&](const Eigen::Vector3d& position, const Eigen::Vector3d& normal_dir) {
    SimPoint point;
    point.position = position;
    point.normal = normal_dir.normalized();
    if (!world->points.empty() && uniform(rng) < options.repeated_fraction) {
      // Repeated structure: the appearance of another point, almost unchanged.
      const size_t other = static_cast<size_t>(uniform(rng) * world->points.size());
      point.descriptor = Perturb(world->points[other].descriptor, 2.0, rng);
    } else {
      point.descriptor = Perturb(centers[pick_cluster(rng)], options.point_descriptor_spread, rng);
    }
    world->points.push_back(point);
  };
  if (!world->city) {
    const double length = road.length();
    GenerateStreetPoints(options, road, {0, length, 0, length, 0, length}, add_point, rng);
    return;
  }
  const auto streets = world->city->Streets();
  Progress progress("generating city points", streets.size());
  for (size_t k = 0; k < streets.size(); ++k) {
    const CityGrid::Street& street = streets[k];
    const double length = (street.to - street.from).norm();
    const double kerb = options.road_half_width + 0.5;
    const double ground_inset = street.north_south ? options.road_half_width : 0;
    GenerateStreetPoints(options, StraightStreet{street.from, (street.to - street.from) / length},
                         {options.facade_offset, length - options.facade_offset, kerb, length - kerb,
                          ground_inset, length - ground_inset},
                         add_point, rng);
    progress.Update(k + 1);
  }
  progress.Done();
}

// A track triangulated from its images' noisy keypoints with the known poses: the midpoint
// linear solution, then Gauss-Newton on the angular errors. Nothing for a track whose rays are
// within 2 deg of parallel or whose point lands behind a camera (a triangulator drops those).
std::optional<Eigen::Vector3d> TriangulateTrack(const SimWorld& world,
                                                const std::vector<CameraFeatures>& images,
                                                const std::vector<Rigid3d>& world_from_rigs,
                                                const std::vector<ColmapTrackElement>& track,
                                                size_t num_cameras) {
  std::vector<Eigen::Vector3d> centers, rays;
  for (const ColmapTrackElement& element : track) {
    const size_t index = element.image_id - 1;
    const size_t frame = index / num_cameras, c = index % num_cameras;
    const Camera& camera = world.rig.cameras[c].camera;
    const FeatureSet& features = images[index].features;
    const Eigen::Vector2d pixel(features.keypoints[2 * element.point2D_idx],
                                features.keypoints[2 * element.point2D_idx + 1]);
    const Rigid3d world_from_cam = world_from_rigs[frame] * world.rig.cameras[c].cam_from_rig.Inverse();
    centers.push_back(world_from_cam.translation);
    rays.push_back((world_from_cam.rotation * camera.CamFromImg(pixel)).normalized());
  }
  double max_angle = 0;
  for (size_t i = 0; i < rays.size(); ++i)
    for (size_t j = i + 1; j < rays.size(); ++j)
      max_angle = std::max(max_angle, std::acos(std::clamp(rays[i].dot(rays[j]), -1.0, 1.0)));
  if (max_angle < 2 * M_PI / 180) return std::nullopt;
  // Midpoint: minimise the squared distances to the rays.
  Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
  Eigen::Vector3d b = Eigen::Vector3d::Zero();
  for (size_t i = 0; i < rays.size(); ++i) {
    const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - rays[i] * rays[i].transpose();
    A += P;
    b += P * centers[i];
  }
  Eigen::Vector3d x = A.ldlt().solve(b);
  for (int iteration = 0; iteration < 5; ++iteration) {
    Eigen::Matrix3d H = Eigen::Matrix3d::Zero();
    Eigen::Vector3d g = Eigen::Vector3d::Zero();
    for (size_t i = 0; i < rays.size(); ++i) {
      const Eigen::Vector3d d = x - centers[i];
      const double n = d.norm();
      const Eigen::Vector3d u = d / n;
      const Eigen::Matrix3d J = (Eigen::Matrix3d::Identity() - u * u.transpose()) / n;
      H += J.transpose() * J;
      g += J.transpose() * (u - rays[i]);
    }
    x -= H.ldlt().solve(g);
  }
  for (size_t i = 0; i < rays.size(); ++i)
    if ((x - centers[i]).dot(rays[i]) <= 0) return std::nullopt;
  if (!x.allFinite()) return std::nullopt;
  return x;
}

// Over 80 lines: the mapping traversal's frames, their observations and tracks, and the COLMAP
// model in one pass whose random draws are keyed by frame and camera; kept whole so that the
// simulated worlds (and every figure measured on them) stay bit-identical.
void GenerateMapping(SimWorld* world, const RoadLoop& road, const PointGrid& grid,
                     const std::vector<std::array<uint8_t, kDescriptorDim>>& centers,
                     const MappingSink& sink) {
  const auto& options = world->options;
  const double mapped = options.map_segment_length > 0 ? options.map_segment_length : road.length();
  const int num_frames = options.map_segment_length > 0
                             ? static_cast<int>(std::floor(mapped / options.map_frame_spacing + 1e-9)) + 1
                             : static_cast<int>(road.length() / options.map_frame_spacing);
  const size_t num_cameras = world->rig.cameras.size();
  ConditionOptions mapping;
  mapping.name = "mapping";
  mapping.descriptor_noise = 3;
  mapping.view_noise = 6;
  mapping.clutter_ratio = 0.1;
  mapping.keypoint_noise_px = 0.5;
  mapping.max_features_per_camera = 100000;

  std::vector<CameraFeatures> images(num_frames * num_cameras);
  std::vector<Rigid3d> world_from_rigs(num_frames);
  auto image_name = [&](int f, size_t c) {
    char name[64];
    std::snprintf(name, sizeof(name), "%s/%06d.png", world->rig.cameras[c].name.c_str(), f);
    return std::string(name);
  };
  Progress progress("simulating mapping traversal", num_frames);
  std::atomic<int> done{0};
  // In chunks of frames: with a sink, each chunk's descriptors go to it and are dropped, so that
  // only keypoints are held for the model (every random draw is keyed by frame and camera).
  constexpr int kChunkFrames = 512;
  for (int chunk = 0; chunk < num_frames; chunk += kChunkFrames) {
    const int chunk_end = std::min(num_frames, chunk + kChunkFrames);
    ParallelFor(chunk_end - chunk, options.num_threads, [&](size_t begin, size_t end) {
      for (size_t f = chunk + begin; f < chunk + end; ++f) {
        const double s = f * options.map_frame_spacing;
        world_from_rigs[f] = WorldFromRigAt(road, s, kMapLane, 0, kRigHeight);
        for (size_t c = 0; c < num_cameras; ++c) {
          std::mt19937_64 rng(Mix(options.seed, 1000 + f, c));
          const auto visible = VisiblePoints(*world, grid, world_from_rigs[f], c);
          images[f * num_cameras + c] =
              DetectFeatures(*world, visible, mapping, options.map_detect_probability, centers,
                             world->rig.cameras[c].camera, rng);
        }
        ++done;
        if (begin == 0) progress.Update(done.load());
      }
    });
    if (!sink) continue;
    // In reverse within the chunk, so that database ids differ from model ids (as in real
    // COLMAP projects; the map builder matches images by name).
    for (size_t i = chunk_end * num_cameras; i-- > static_cast<size_t>(chunk) * num_cameras;) {
      FeatureSet& features = images[i].features;
      sink(image_name(static_cast<int>(i / num_cameras), i % num_cameras), i % num_cameras, features);
      std::vector<uint8_t>().swap(features.descriptors);
    }
  }
  progress.Done();

  // COLMAP model: one camera per rig camera, one image per (frame, camera), points seen >= 2x.
  ColmapModel& model = world->model;
  for (size_t c = 0; c < num_cameras; ++c)
    model.cameras[static_cast<uint32_t>(c + 1)] = world->rig.cameras[c].camera;
  std::vector<std::vector<ColmapTrackElement>> tracks(world->points.size());
  for (int f = 0; f < num_frames; ++f) {
    for (size_t c = 0; c < num_cameras; ++c) {
      const uint32_t image_id = static_cast<uint32_t>(f * num_cameras + c + 1);
      const auto& camera_features = images[f * num_cameras + c];
      for (size_t i = 0; i < camera_features.point_of_feature.size(); ++i) {
        const int64_t point = camera_features.point_of_feature[i];
        if (point >= 0) tracks[point].push_back({image_id, static_cast<uint32_t>(i)});
      }
    }
  }
  std::vector<int64_t> point3D_id(world->points.size(), kInvalidPoint3DId);
  std::mt19937_64 rng(Mix(options.seed, 7));
  std::normal_distribution<double> position_noise(0, options.map_point_noise);
  uint64_t next_id = 1;
  for (size_t p = 0; p < world->points.size(); ++p) {
    if (tracks[p].size() < 2) continue;
    ColmapPoint3D point;
    if (options.map_points == "triangulate") {
      const std::optional<Eigen::Vector3d> xyz =
          TriangulateTrack(*world, images, world_from_rigs, tracks[p], num_cameras);
      if (!xyz) continue;  // too short a baseline, as a triangulator would drop it
      point.xyz = *xyz;
    } else {
      point.xyz = world->points[p].position +
                  Eigen::Vector3d(position_noise(rng), position_noise(rng), position_noise(rng));
    }
    point3D_id[p] = static_cast<int64_t>(next_id);
    point.track = std::move(tracks[p]);
    model.points3D[next_id++] = std::move(point);
  }
  for (int f = 0; f < num_frames; ++f) {
    for (size_t c = 0; c < num_cameras; ++c) {
      auto& camera_features = images[f * num_cameras + c];
      ColmapImage image;
      image.image_id = static_cast<uint32_t>(f * num_cameras + c + 1);
      image.camera_id = static_cast<uint32_t>(c + 1);
      image.name = image_name(f, c);
      image.cam_from_world = world->rig.cameras[c].cam_from_rig * world_from_rigs[f].Inverse();
      for (size_t i = 0; i < camera_features.point_of_feature.size(); ++i) {
        const int64_t point = camera_features.point_of_feature[i];
        ColmapPoint2D point2D;
        point2D.xy = {camera_features.features.keypoints[2 * i],
                      camera_features.features.keypoints[2 * i + 1]};
        point2D.point3D_id = point >= 0 ? point3D_id[point] : kInvalidPoint3DId;
        image.points2D.push_back(point2D);
      }
      if (sink)
        std::vector<float>().swap(camera_features.features.keypoints);  // in points2D now
      else
        world->database_images.emplace_back(image.name, std::move(camera_features.features));
      model.images[image.image_id] = std::move(image);
    }
  }
}

QuerySet GenerateQueries(const SimWorld& world, const RoadLoop& road, const PointGrid& grid,
                         const std::vector<std::array<uint8_t, kDescriptorDim>>& centers,
                         const ConditionOptions& condition, uint64_t condition_index) {
  const auto& options = world.options;
  QuerySet set;
  set.condition = condition;
  set.traversal.rig = world.rig;
  std::mt19937_64 rng(Mix(options.seed, 5000 + condition_index));
  std::normal_distribution<double> normal(0, 1);
  std::uniform_real_distribution<double> uniform(0, 1);
  double s0 = road.length() * uniform(rng);
  double duration = (options.query_length > 0 ? options.query_length : road.length()) / options.speed;
  if (options.map_segment_length > 0) {
    // Along the mapped segment only, from its start.
    s0 = 0;
    duration = options.map_segment_length / options.speed;
  }
  const int num_steps = static_cast<int>(duration * options.vio_rate);
  const int steps_per_frame =
      std::max(1, static_cast<int>(std::lround(options.query_frame_spacing / options.speed *
                                               options.vio_rate)));
  auto pose_at = [&](double t) {
    const double s = s0 + options.speed * t;
    const double lateral = condition.lane_offset + 0.5 * std::sin(2 * M_PI * s / 150);
    const double yaw = (2.0 * M_PI / 180) * std::sin(2 * M_PI * s / 80);
    return WorldFromRigAt(road, s, lateral, yaw, kRigHeight + 0.05 * std::sin(s / 13));
  };
  for (int k = 0; k <= num_steps; ++k) {
    const double t = k / options.vio_rate;
    set.ground_truth_vio.push_back({t, pose_at(t)});
  }
  set.traversal.vio = SimulateVio(set.ground_truth_vio, options, rng);
  // Localization frames with GPS priors.
  std::vector<int> frame_steps;
  for (int k = 0; k <= num_steps; k += steps_per_frame) frame_steps.push_back(k);
  set.traversal.frames.resize(frame_steps.size());
  const AppearanceGains gains = MakeAppearanceGains(condition, Mix(options.seed, 7000 + condition_index));
  set.ground_truth.resize(frame_steps.size());
  if (condition.exposure_delay_sigma_s > 0) set.ground_truth_at_exposure.resize(frame_steps.size());
  set.traversal.gps.resize(frame_steps.size());
  ParallelFor(frame_steps.size(), options.num_threads, [&](size_t begin, size_t end) {
    for (size_t i = begin; i < end; ++i) {
      const double t = frame_steps[i] / options.vio_rate;
      const Rigid3d world_from_rig = pose_at(t);
      set.ground_truth[i] = {t, world_from_rig};
      RigFrame& frame = set.traversal.frames[i];
      frame.timestamp = t;
      double exposure_delay = 0;
      if (condition.exposure_delay_sigma_s > 0) {
        std::mt19937_64 exposure_rng(Mix(options.seed, 8000 + condition_index, i));
        exposure_delay = std::abs(condition.exposure_delay_sigma_s *
                                  std::normal_distribution<double>(0, 1)(exposure_rng));
        set.ground_truth_at_exposure[i] = {t, pose_at(t + exposure_delay)};
      }
      for (size_t c = 0; c < world.rig.cameras.size(); ++c) {
        std::mt19937_64 frame_rng(Mix(options.seed, 100000 * (condition_index + 1) + i, c));
        const double exposure = exposure_delay + static_cast<double>(c) * options.camera_trigger_offset_s;
        const Rigid3d world_from_rig_at_exposure = exposure == 0 ? world_from_rig : pose_at(t + exposure);
        const auto visible = VisiblePoints(world, grid, world_from_rig_at_exposure, c);
        frame.cameras.push_back(DetectFeatures(world, visible, condition,
                                               condition.detect_probability, centers,
                                               world.rig.cameras[c].camera, frame_rng,
                                               condition.appearance_gain_sigma > 0 ? &gains : nullptr)
                                    .features);
      }
      // GPS as in the paper's experiments: offset ~N(0, sigma) in a uniform direction.
      std::mt19937_64 gps_rng(Mix(options.seed, 900000 + 1000 * condition_index + i));
      std::normal_distribution<double> gps_normal(0, 1);
      std::uniform_real_distribution<double> gps_uniform(0, 2 * M_PI);
      const double direction = gps_uniform(gps_rng);
      const double offset = options.gps_sigma_position * gps_normal(gps_rng);
      GpsPrior& gps = set.traversal.gps[i];
      gps.timestamp = t;
      gps.position_in_world = world_from_rig.translation +
                              offset * Eigen::Vector3d(std::cos(direction), std::sin(direction), 0);
      gps.heading = YawOf(world_from_rig.rotation) +
                    options.gps_sigma_heading_deg * M_PI / 180 * gps_normal(gps_rng);
      // What the fix states is the offset's per-axis sigma: along a uniform direction, an
      // offset of sigma N(0, 1) has sigma / sqrt(2) in each horizontal axis (its second moment).
      // Stating sigma made the fused pose before tracking 2x too wide in variance (90.7 % of its
      // errors within the 68 % radius over 20 robotcar traversals; docs/BENCHMARKS.md).
      gps.sigma_position = options.gps_sigma_position / std::sqrt(2.0);
      gps.sigma_heading = options.gps_sigma_heading_deg * M_PI / 180;
    }
  });
  return set;
}

}  // namespace

ConditionOptions SunnyCondition() {
  ConditionOptions condition;
  condition.name = "sunny";
  condition.descriptor_noise = 4;
  condition.view_noise = 8;
  condition.detect_probability = 0.85;
  condition.clutter_ratio = 0.15;
  condition.lane_offset = 1.5;
  return condition;
}

ConditionOptions OvercastCondition() {
  ConditionOptions condition;
  condition.name = "overcast";
  condition.descriptor_noise = 9;
  condition.view_noise = 10;
  condition.detect_probability = 0.45;
  condition.clutter_ratio = 0.8;
  condition.keypoint_noise_px = 1.0;
  condition.lane_offset = 1.5;
  return condition;
}

ConditionOptions NightCondition() {
  ConditionOptions condition;
  condition.name = "night";
  condition.descriptor_noise = 10;
  condition.view_noise = 12;
  condition.detect_probability = 0.4;
  condition.clutter_ratio = 1.2;
  condition.keypoint_noise_px = 2.0;
  condition.appearance_gain_sigma = 0.09;
  condition.exposure_delay_sigma_s = 0.042;
  condition.lane_offset = 1.5;
  return condition;
}

ConditionOptions DuskCondition() {
  ConditionOptions condition;
  condition.name = "dusk";
  condition.descriptor_noise = 6;
  condition.view_noise = 9;
  condition.detect_probability = 0.66;
  condition.clutter_ratio = 0.55;
  condition.keypoint_noise_px = 1.5;
  condition.appearance_gain_sigma = 0.055;
  condition.exposure_delay_sigma_s = 0.036;
  condition.lane_offset = 1.5;
  return condition;
}

std::string RepeatedCondition(const std::string& name) {
  const size_t dash = name.rfind('-');
  if (dash == std::string::npos || dash == 0 || dash + 1 >= name.size() || name.size() - dash > 3 ||
      !std::all_of(name.begin() + dash + 1, name.end(), [](char ch) { return ch >= '0' && ch <= '9'; }))
    return name;
  return std::stoi(name.substr(dash + 1)) >= 2 ? name.substr(0, dash) : name;
}

ConditionOptions ConditionByName(const std::string& name) {
  if (name == "sunny") return SunnyCondition();
  if (name == "overcast") return OvercastCondition();
  if (name == "night") return NightCondition();
  if (name == "dusk") return DuskCondition();
  // A repeat traversal: NAME-K. It takes its draws from its own place in the world's list of
  // conditions, like any other condition.
  const std::string base = RepeatedCondition(name);
  if (base != name && (base == "sunny" || base == "overcast" || base == "night" || base == "dusk")) {
    ConditionOptions condition = ConditionByName(base);
    condition.name = name;
    return condition;
  }
  ThrowInputError("condition '", name,
                  "' is unknown (sunny, overcast, night, dusk, or one of them as NAME-K with K = 2..99 "
                  "for its K-th traversal)");
}

ExposureTiming StatedExposureTiming(const ConditionOptions& condition) {
  ExposureTiming timing;
  if (!(condition.exposure_delay_sigma_s > 0)) return timing;
  timing.delay_mean_s = condition.exposure_delay_sigma_s * std::sqrt(2 / M_PI);
  timing.delay_sigma_s = condition.exposure_delay_sigma_s * std::sqrt(1 - 2 / M_PI);
  return timing;
}

void SimOptions::Check() const {
  auto require = [](bool ok, const std::string& name, double value, const std::string& rule) {
    RIGLOC_CHECK_INPUT(ok, name, " = ", value, ". Violated constraint: ", rule);
  };
  require(loop_length >= 100 && loop_length <= 100000, "loop_length", loop_length,
          "100 <= loop_length <= 100000 (metres)");
  require(facade_density > 0 && facade_density <= 20, "facade_density", facade_density,
          "0 < facade_density <= 20");
  require(ground_density >= 0 && ground_density <= 20, "ground_density", ground_density,
          "0 <= ground_density <= 20");
  require(appearance_clusters >= 1, "appearance_clusters", appearance_clusters, ">= 1");
  require(image_width >= 16 && image_height >= 16, "image_width", image_width,
          "images of at least 16x16");
  require(focal_length > 0, "focal_length", focal_length, "> 0");
  require(map_frame_spacing > 0, "map_frame_spacing", map_frame_spacing, "> 0");
  require(query_frame_spacing > 0, "query_frame_spacing", query_frame_spacing, "> 0");
  require(speed > 0, "speed", speed, "> 0");
  require(vio_rate > 0, "vio_rate", vio_rate, "> 0");
  require(num_threads >= 1, "num_threads", num_threads, ">= 1");
  require(max_features_per_camera >= 1, "max_features_per_camera", max_features_per_camera,
          ">= 1");
  RIGLOC_CHECK_INPUT(camera_model == "PINHOLE" || camera_model == "OPENCV_FISHEYE",
                     "camera_model = ", camera_model,
                     ". Violated constraint: PINHOLE or OPENCV_FISHEYE");
  for (size_t c = 0; c < conditions.size(); ++c) {
    ConditionByName(conditions[c]);
    for (size_t d = 0; d < c; ++d)
      RIGLOC_CHECK_INPUT(conditions[d] != conditions[c], "conditions: '", conditions[c],
                         "' is listed twice (a second traversal under it is '", conditions[c], "-2')");
  }
  RIGLOC_CHECK_INPUT(rig_layout == "front-left-rear-right" || rig_layout == "left-rear-right" ||
                         rig_layout == "car6",
                     "rig_layout = ", rig_layout,
                     ". Violated constraint: front-left-rear-right, left-rear-right or car6");
  RIGLOC_CHECK_INPUT(map_points == "noise" || map_points == "triangulate", "map_points = ",
                     map_points, ". Violated constraint: noise or triangulate");
  require(std::abs(camera_trigger_offset_s) <= 0.1, "camera_trigger_offset_s",
          camera_trigger_offset_s, "|camera_trigger_offset_s| <= 0.1 s");
  require(map_segment_length >= 0 && map_segment_length <= loop_length, "map_segment_length",
          map_segment_length, "0 <= map_segment_length <= loop_length");
  require(query_length >= 0 && query_length <= 1e6, "query_length", query_length,
          "0 <= query_length <= 1e6 (metres; 0: the whole loop or route)");
  if (city_blocks_x != 0 || city_blocks_y != 0) {
    CityGrid(city_blocks_x, city_blocks_y, city_block_size, facade_offset);  // throws if invalid
    require(map_segment_length == 0, "map_segment_length", map_segment_length,
            "0 in a city (the mapping traversal drives the whole route)");
  }
}

RigCalibration MakeRig(const SimOptions& options) {
  RigCalibration rig;
  // Camera axes (x right, y down, z forward) for a camera looking along rig +x:
  // cam x = -rig y, cam y = -rig z, cam z = rig x.
  Eigen::Matrix3d rig_from_front;
  rig_from_front.col(0) = -Eigen::Vector3d::UnitY();
  rig_from_front.col(1) = -Eigen::Vector3d::UnitZ();
  rig_from_front.col(2) = Eigen::Vector3d::UnitX();
  struct Mount {
    const char* name;
    double yaw;
    Eigen::Vector3d position_in_rig;
  };
  const Mount four[] = {{"front", 0, {1.5, 0, 0}},
                        {"left", M_PI / 2, {0.2, 0.8, 0}},
                        {"rear", M_PI, {-1.0, 0, 0}},
                        {"right", -M_PI / 2, {0.2, -0.8, 0}}};
  // A car body of 4.5 x 1.8 m, the rig frame at its centre.
  const Mount six[] = {{"front", 0, {2.2, 0, 0}},
                       {"front-left", M_PI / 3, {1.6, 0.9, 0}},
                       {"rear-left", 2 * M_PI / 3, {-1.6, 0.9, 0}},
                       {"rear", M_PI, {-2.2, 0, 0}},
                       {"rear-right", -2 * M_PI / 3, {-1.6, -0.9, 0}},
                       {"front-right", -M_PI / 3, {1.6, -0.9, 0}}};
  std::vector<Mount> mounts(std::begin(four), std::end(four));
  if (options.rig_layout == "car6") mounts.assign(std::begin(six), std::end(six));
  for (const auto& mount : mounts) {
    if (options.rig_layout == "left-rear-right" && std::string(mount.name) == "front") continue;
    RigCamera camera;
    camera.name = mount.name;
    camera.camera.model = CameraModelFromName(options.camera_model);
    camera.camera.width = options.image_width;
    camera.camera.height = options.image_height;
    const double cx = options.image_width / 2.0, cy = options.image_height / 2.0;
    if (camera.camera.model == CameraModelId::kOpenCVFisheye)
      camera.camera.params = {options.focal_length, options.focal_length, cx, cy, 0.02, -0.005,
                              0.001, 0};
    else
      camera.camera.params = {options.focal_length, options.focal_length, cx, cy};
    const Eigen::Quaterniond rig_from_cam(YawRotation(mount.yaw).toRotationMatrix() *
                                          rig_from_front);
    camera.cam_from_rig = Rigid3d(rig_from_cam, mount.position_in_rig).Inverse();
    rig.cameras.push_back(camera);
  }
  return rig;
}

std::vector<VioMotion> SimulateVio(const std::vector<StampedPose>& ground_truth,
                                   const SimOptions& options, std::mt19937_64& rng) {
  // True relative motion with white noise, a scale error and a yaw-rate bias random walk.
  std::normal_distribution<double> normal(0, 1);
  std::vector<VioMotion> vio;
  if (ground_truth.size() < 2) return vio;
  vio.reserve(ground_truth.size() - 1);
  double yaw_bias = 0;
  for (size_t k = 1; k < ground_truth.size(); ++k) {
    const Rigid3d truth = ground_truth[k - 1].world_from_rig.Inverse() * ground_truth[k].world_from_rig;
    yaw_bias += options.vio_yaw_bias_walk * normal(rng);
    const Eigen::Vector3d rotation_noise =
        options.vio_rotation_noise * Eigen::Vector3d(normal(rng), normal(rng), normal(rng)) +
        Eigen::Vector3d(0, 0, yaw_bias);
    const Eigen::Quaterniond noisy_rotation =
        truth.rotation *
        Eigen::Quaterniond(Eigen::AngleAxisd(rotation_noise.norm(),
                                             rotation_noise.norm() > 0
                                                 ? rotation_noise.normalized()
                                                 : Eigen::Vector3d::UnitZ()));
    const Eigen::Vector3d noisy_translation =
        (1 + options.vio_scale_error) * truth.translation +
        options.vio_translation_noise * Eigen::Vector3d(normal(rng), normal(rng), normal(rng));
    vio.push_back({ground_truth[k - 1].timestamp, ground_truth[k].timestamp,
                   Rigid3d(noisy_rotation, noisy_translation), options.vio_translation_noise,
                   options.vio_rotation_noise});
  }
  return vio;
}

SimWorld SimulateWorld(const SimOptions& options, const MappingSink& sink) {
  options.Check();
  SimWorld world;
  world.options = options;
  world.rig = MakeRig(options);
  if (options.city_blocks_x > 0)
    world.city.emplace(options.city_blocks_x, options.city_blocks_y, options.city_block_size,
                       options.facade_offset);
  const RoadLoop road = world.city ? RoadLoop::Through(world.city->Route(), kCityTurnRadius)
                                   : RoadLoop(options.loop_length, options.corner_radius);
  std::mt19937_64 rng(options.seed);
  const auto centers = MakeAppearanceCenters(options, rng);
  GeneratePoints(&world, road, centers, rng);
  if (world.city)
    spdlog::info("world: a city of {} x {} blocks of {:.0f} m, {:.1f} km of streets, a {:.1f} km route, {} points",
                 options.city_blocks_x, options.city_blocks_y, options.city_block_size,
                 world.city->street_length() / 1000, road.length() / 1000, world.points.size());
  else
    spdlog::info("world: {:.0f} m loop, {} points", road.length(), world.points.size());
  const PointGrid grid(world.points, 20.0);
  GenerateMapping(&world, road, grid, centers, sink);
  spdlog::info("mapping: {} images, {} triangulated points", world.model.images.size(),
               world.model.points3D.size());
  for (size_t c = 0; c < options.conditions.size(); ++c) {
    ConditionOptions condition = ConditionByName(options.conditions[c]);
    condition.max_features_per_camera = options.max_features_per_camera;
    condition.clutter_ratio *= options.clutter_scale;
    world.queries.push_back(GenerateQueries(world, road, grid, centers, condition, c));
    size_t features = 0;
    for (const auto& frame : world.queries.back().traversal.frames)
      for (const auto& camera : frame.cameras) features += camera.size();
    const size_t images = world.queries.back().traversal.frames.size() * world.rig.cameras.size();
    spdlog::info("queries '{}': {} frames, {:.0f} features per camera", options.conditions[c],
                 world.queries.back().traversal.frames.size(),
                 images ? static_cast<double>(features) / images : 0.0);
  }
  return world;
}

void WriteWorld(const SimWorld& world, const std::string& folder, bool text_model, bool write_database) {
  namespace fs = std::filesystem;
  const fs::path map_folder = fs::path(folder) / "map";
  fs::create_directories(map_folder / "sparse");
  if (text_model)
    WriteColmapModelText(world.model, (map_folder / "sparse").string());
  else
    WriteColmapModelBinary(world.model, (map_folder / "sparse").string());
  if (write_database) {
    const std::string path = (map_folder / "database.db").string();
    ColmapDatabase database = ColmapDatabase::Create(path);
    database.BeginTransaction();
    std::vector<uint32_t> camera_ids;
    for (const auto& [id, camera] : world.model.cameras)
      camera_ids.push_back(database.WriteCamera(camera));
    Progress progress("writing database", world.database_images.size());
    size_t done = 0;
    // Database ids are assigned in insertion order; insert in reverse to exercise the name-based
    // mapping between model and database, as with real COLMAP databases.
    // database_images[i] is model image i + 1 (see GenerateMapping).
    for (size_t i = world.database_images.size(); i-- > 0;) {
      const auto& [name, features] = world.database_images[i];
      const ColmapImage& image = world.model.images.at(static_cast<uint32_t>(i + 1));
      RIGLOC_ASSERT(image.name == name);
      const uint32_t id = database.WriteImage(name, camera_ids[image.camera_id - 1]);
      database.WriteFeatures(id, features);
      progress.Update(++done);
    }
    database.Commit();
    progress.Done();
  }
  {
    char origin[128];
    std::snprintf(origin, sizeof(origin), "%.9f %.9f %.3f\n", world.options.origin_latitude_deg,
                  world.options.origin_longitude_deg, world.options.origin_altitude_m);
    WriteFileAtomically((map_folder / "geo_origin.txt").string(), origin);
  }
  for (const auto& query : world.queries) {
    const fs::path query_folder = fs::path(folder) / "queries" / query.condition.name;
    fs::create_directories(query_folder);
    WriteRigCalibration((query_folder / "rig.txt").string(), query.traversal.rig);
    WriteRigFrames((query_folder / "frames.bin").string(), query.traversal.rig.cameras.size(),
                   query.traversal.frames);
    WriteTumFile((query_folder / "groundtruth.txt").string(), query.ground_truth);
    WriteTumFile((query_folder / "groundtruth_vio.txt").string(), query.ground_truth_vio);
    if (!query.ground_truth_at_exposure.empty())
      WriteTumFile((query_folder / "groundtruth_at_exposure.txt").string(), query.ground_truth_at_exposure);
    WriteGpsPriors((query_folder / "gps.txt").string(), query.traversal.gps);
    WriteVioMotions((query_folder / "vio.txt").string(), query.traversal.vio);
    const ExposureTiming timing = StatedExposureTiming(query.condition);
    if (timing.stated()) WriteExposureTiming((query_folder / "exposure_timing.txt").string(), timing);
  }
}

}  // namespace rigloc

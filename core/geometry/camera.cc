#include "core/geometry/camera.h"

#include <algorithm>
#include <Eigen/LU>
#include <cmath>

#include "core/util/error.h"

namespace rigloc {
namespace {

struct ModelInfo {
  CameraModelId id;
  const char* name;
  int colmap_id;
  size_t num_params;
};

constexpr ModelInfo kModels[] = {
    {CameraModelId::kSimplePinhole, "SIMPLE_PINHOLE", 0, 3},
    {CameraModelId::kPinhole, "PINHOLE", 1, 4},
    {CameraModelId::kSimpleRadial, "SIMPLE_RADIAL", 2, 4},
    {CameraModelId::kRadial, "RADIAL", 3, 5},
    {CameraModelId::kOpenCV, "OPENCV", 4, 8},
    {CameraModelId::kOpenCVFisheye, "OPENCV_FISHEYE", 5, 8},
};

const ModelInfo& Info(CameraModelId model) {
  for (const auto& info : kModels)
    if (info.id == model) return info;
  RIGLOC_ASSERT(false);
}

struct Intrinsics {
  double fx, fy, cx, cy;
};

Intrinsics IntrinsicsOf(const Camera& camera) {
  const auto& p = camera.params;
  switch (camera.model) {
    case CameraModelId::kSimplePinhole:
    case CameraModelId::kSimpleRadial:
    case CameraModelId::kRadial:
      return {p[0], p[0], p[1], p[2]};
    default:
      return {p[0], p[1], p[2], p[3]};
  }
}

// Distortion offset (du, dv) of normalized coordinates for the perspective models.
Eigen::Vector2d Distortion(const Camera& camera, const Eigen::Vector2d& uv) {
  const auto& p = camera.params;
  const double u = uv.x(), v = uv.y();
  const double r2 = u * u + v * v;
  switch (camera.model) {
    case CameraModelId::kSimplePinhole:
    case CameraModelId::kPinhole:
      return Eigen::Vector2d::Zero();
    case CameraModelId::kSimpleRadial: {
      const double radial = p[3] * r2;
      return {u * radial, v * radial};
    }
    case CameraModelId::kRadial: {
      const double radial = p[3] * r2 + p[4] * r2 * r2;
      return {u * radial, v * radial};
    }
    case CameraModelId::kOpenCV: {
      const double k1 = p[4], k2 = p[5], p1 = p[6], p2 = p[7];
      const double radial = k1 * r2 + k2 * r2 * r2;
      return {u * radial + 2 * p1 * u * v + p2 * (r2 + 2 * u * u),
              v * radial + 2 * p2 * u * v + p1 * (r2 + 2 * v * v)};
    }
    case CameraModelId::kOpenCVFisheye:
      break;
  }
  RIGLOC_ASSERT(false);
}

// Inverts uv + Distortion(uv) = distorted by Newton's method with a numeric Jacobian.
Eigen::Vector2d Undistort(const Camera& camera, const Eigen::Vector2d& distorted) {
  Eigen::Vector2d uv = distorted;
  for (int iteration = 0; iteration < 100; ++iteration) {
    const Eigen::Vector2d residual = uv + Distortion(camera, uv) - distorted;
    if (residual.squaredNorm() < 1e-24) break;
    Eigen::Matrix2d jacobian;
    const double step = 1e-7 * std::max(1.0, uv.norm());
    for (int axis = 0; axis < 2; ++axis) {
      Eigen::Vector2d shifted = uv;
      shifted[axis] += step;
      jacobian.col(axis) = (shifted + Distortion(camera, shifted) - distorted - residual) / step;
    }
    uv -= jacobian.inverse() * residual;
  }
  return uv;
}

// Equidistant fisheye: theta_d(theta) and its derivative.
double FisheyeThetaD(const std::vector<double>& p, double theta) {
  const double t2 = theta * theta;
  return theta * (1 + t2 * (p[4] + t2 * (p[5] + t2 * (p[6] + t2 * p[7]))));
}
double FisheyeThetaDDerivative(const std::vector<double>& p, double theta) {
  const double t2 = theta * theta;
  return 1 + t2 * (3 * p[4] + t2 * (5 * p[5] + t2 * (7 * p[6] + t2 * 9 * p[7])));
}

}  // namespace

std::string CameraModelName(CameraModelId model) { return Info(model).name; }

CameraModelId CameraModelFromName(const std::string& name) {
  for (const auto& info : kModels)
    if (name == info.name) return info.id;
  ThrowInputError("camera model '", name,
                  "' is not supported (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, "
                  "OPENCV_FISHEYE)");
}

int CameraModelColmapId(CameraModelId model) { return Info(model).colmap_id; }

CameraModelId CameraModelFromColmapId(int id) {
  for (const auto& info : kModels)
    if (id == info.colmap_id) return info.id;
  ThrowInputError("COLMAP camera model id ", id, " is not supported");
}

size_t CameraModelNumParams(CameraModelId model) { return Info(model).num_params; }

void Camera::Check(const std::string& what) const {
  RIGLOC_CHECK_INPUT(width > 0 && height > 0, what, ": image size ", width, "x", height,
                     " must be positive");
  RIGLOC_CHECK_INPUT(params.size() == CameraModelNumParams(model), what, ": model ",
                     CameraModelName(model), " takes ", CameraModelNumParams(model),
                     " parameters, got ", params.size());
  for (size_t i = 0; i < params.size(); ++i)
    RIGLOC_CHECK_INPUT(std::isfinite(params[i]), what, ": parameter ", i, " is not finite");
  const Intrinsics intrinsics = IntrinsicsOf(*this);
  RIGLOC_CHECK_INPUT(intrinsics.fx > 0 && intrinsics.fy > 0, what,
                     ": focal length must be positive, got ", intrinsics.fx, ", ", intrinsics.fy);
  // A focal length far beyond the image size (a field of view under 0.006 deg) describes no real
  // camera and makes every angular threshold vanish (RANSAC then runs to its limit); far below
  // it, no lens maps the image. 1000 x the larger side is a 0.06 deg field of view.
  const double size = std::max(width, height);
  RIGLOC_CHECK_INPUT(intrinsics.fx <= 1000 * size && intrinsics.fy <= 1000 * size &&
                         intrinsics.fx >= 1e-3 * size && intrinsics.fy >= 1e-3 * size,
                     what, ": focal length ", intrinsics.fx, ", ", intrinsics.fy,
                     " px is implausible for a ", width, "x", height,
                     " image (must be within 0.001..1000 x the larger side)");
}

double Camera::MeanFocalLength() const {
  const Intrinsics intrinsics = IntrinsicsOf(*this);
  return 0.5 * (intrinsics.fx + intrinsics.fy);
}

std::optional<Eigen::Vector2d> Camera::ImgFromCam(const Eigen::Vector3d& point_in_cam) const {
  const Intrinsics k = IntrinsicsOf(*this);
  if (model == CameraModelId::kOpenCVFisheye) {
    const double r = point_in_cam.head<2>().norm();
    const double theta = std::atan2(r, point_in_cam.z());
    if (r < 1e-15) {
      if (point_in_cam.z() <= 0) return std::nullopt;
      return Eigen::Vector2d(k.cx, k.cy);
    }
    // Beyond the angle where theta_d stops growing the projection is not injective.
    if (FisheyeThetaDDerivative(params, theta) <= 0) return std::nullopt;
    const double scale = FisheyeThetaD(params, theta) / r;
    return Eigen::Vector2d(k.fx * scale * point_in_cam.x() + k.cx,
                           k.fy * scale * point_in_cam.y() + k.cy);
  }
  if (point_in_cam.z() <= 1e-12) return std::nullopt;
  const Eigen::Vector2d uv = point_in_cam.head<2>() / point_in_cam.z();
  const Eigen::Vector2d distorted = uv + Distortion(*this, uv);
  return Eigen::Vector2d(k.fx * distorted.x() + k.cx, k.fy * distorted.y() + k.cy);
}

Eigen::Vector3d Camera::CamFromImg(const Eigen::Vector2d& pixel) const {
  const Intrinsics k = IntrinsicsOf(*this);
  const Eigen::Vector2d m((pixel.x() - k.cx) / k.fx, (pixel.y() - k.cy) / k.fy);
  if (model == CameraModelId::kOpenCVFisheye) {
    const double theta_d = m.norm();
    if (theta_d < 1e-15) return Eigen::Vector3d::UnitZ();
    double theta = theta_d;
    for (int iteration = 0; iteration < 50; ++iteration) {
      const double step =
          (FisheyeThetaD(params, theta) - theta_d) / FisheyeThetaDDerivative(params, theta);
      theta -= step;
      if (std::abs(step) < 1e-14) break;
    }
    const double s = std::sin(theta) / theta_d;
    return Eigen::Vector3d(s * m.x(), s * m.y(), std::cos(theta)).normalized();
  }
  const Eigen::Vector2d uv = Undistort(*this, m);
  return Eigen::Vector3d(uv.x(), uv.y(), 1.0).normalized();
}

double Camera::MaxRayAngle() const {
  if (model != CameraModelId::kOpenCVFisheye) return M_PI / 2;
  constexpr int kSteps = 3600;
  for (int i = 1; i <= kSteps; ++i) {
    const double theta = M_PI * i / kSteps;
    if (FisheyeThetaDDerivative(params, theta) <= 0) return M_PI * (i - 1) / kSteps;
  }
  return M_PI;
}

}  // namespace rigloc

#include "core/geometry/geodetic.h"

#include <GeographicLib/Geocentric.hpp>
#include <GeographicLib/LocalCartesian.hpp>

#include <cmath>

namespace rigloc {
namespace {
constexpr double kDegrees = 180 / M_PI;

GeographicLib::LocalCartesian EnuAt(const Geodetic& origin) {
  return GeographicLib::LocalCartesian(origin.latitude * kDegrees, origin.longitude * kDegrees,
                                       origin.altitude, GeographicLib::Geocentric::WGS84());
}
}  // namespace

Eigen::Vector3d GeodeticToEcef(const Geodetic& g) {
  Eigen::Vector3d ecef;
  GeographicLib::Geocentric::WGS84().Forward(g.latitude * kDegrees, g.longitude * kDegrees, g.altitude,
                                             ecef.x(), ecef.y(), ecef.z());
  return ecef;
}

Geodetic EcefToGeodetic(const Eigen::Vector3d& ecef) {
  double latitude = 0, longitude = 0, altitude = 0;
  GeographicLib::Geocentric::WGS84().Reverse(ecef.x(), ecef.y(), ecef.z(), latitude, longitude, altitude);
  return {latitude / kDegrees, longitude / kDegrees, altitude};
}

Eigen::Vector3d GeodeticToEnu(const Geodetic& point, const Geodetic& origin) {
  Eigen::Vector3d enu;
  EnuAt(origin).Forward(point.latitude * kDegrees, point.longitude * kDegrees, point.altitude, enu.x(),
                        enu.y(), enu.z());
  return enu;
}

Geodetic EnuToGeodetic(const Eigen::Vector3d& enu, const Geodetic& origin) {
  double latitude = 0, longitude = 0, altitude = 0;
  EnuAt(origin).Reverse(enu.x(), enu.y(), enu.z(), latitude, longitude, altitude);
  return {latitude / kDegrees, longitude / kDegrees, altitude};
}

}  // namespace rigloc

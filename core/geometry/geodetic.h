// WGS84 geodetic coordinates and the local east-north-up (ENU) frame of a geodetic origin.
// The synthetic world's map frame is ENU at its origin (x east, y north, z up), so a GPS fix
// (latitude, longitude, altitude) becomes a map-frame position with GeodeticToEnu. Computed by
// GeographicLib (Geocentric::WGS84, LocalCartesian: exact to round-off); radians at this
// interface, as everywhere inside rigloc.
#pragma once

#include <Eigen/Core>

namespace rigloc {

struct Geodetic {
  double latitude = 0;   // radians
  double longitude = 0;  // radians
  double altitude = 0;   // metres above the WGS84 ellipsoid
};

Eigen::Vector3d GeodeticToEcef(const Geodetic& geodetic);
Geodetic EcefToGeodetic(const Eigen::Vector3d& ecef);
// Position of `point` in the ENU frame at `origin`, and back.
Eigen::Vector3d GeodeticToEnu(const Geodetic& point, const Geodetic& origin);
Geodetic EnuToGeodetic(const Eigen::Vector3d& enu, const Geodetic& origin);

}  // namespace rigloc

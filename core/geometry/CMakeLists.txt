rigloc_library(geometry SOURCES camera.cc geodetic.cc rigid3.cc DEPS rigloc::util Eigen3::Eigen ${GeographicLib_LIBRARIES})

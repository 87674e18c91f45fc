rigloc_library(pose SOURCES calibrated_refinement.cc generalized_absolute_pose.cc iterative_ransac.cc DEPS rigloc::geometry opengv Ceres::ceres)

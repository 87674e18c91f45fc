rigloc_library(pose SOURCES calibrated_refinement.cc generalized_absolute_pose.cc iterative_ransac.cc pose_uncertainty.cc DEPS rigloc::geometry opengv)

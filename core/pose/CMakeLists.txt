rigloc_library(pose SOURCES calibrated_refinement.cc generalized_absolute_pose.cc iterative_ransac.cc pose_uncertainty.cc pose_ambiguity.cc exposure_timing.cc DEPS rigloc::geometry opengv)

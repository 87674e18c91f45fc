rigloc_library(eval SOURCES calibration.cc chart.cc evaluation.cc plot.cc rig_perturbation.cc trajectory.cc DEPS rigloc::io rigloc::pose opencv_core opencv_imgproc opencv_imgcodecs)
target_include_directories(rigloc_eval PRIVATE ${OpenCV_INCLUDE_DIRS})

rigloc_library(eval SOURCES calibration.cc canvas.cc chart.cc evaluation.cc plot.cc rig_perturbation.cc trajectory.cc
               DEPS rigloc::io rigloc::pose PkgConfig::Cairo)

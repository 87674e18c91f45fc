rigloc_library(fusion SOURCES vio_buffer.cc sliding_window.cc window_back_end.cc fusion_front_end.cc
               pose_fusion.cc
               DEPS rigloc::io rigloc::pose rigloc::prior Ceres::ceres)

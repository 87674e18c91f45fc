rigloc_library(mapping SOURCES colmap_cli.cc pose_agreement.cc DEPS rigloc::io spdlog::spdlog)

rigloc_library(mapping SOURCES colmap_cli.cc DEPS rigloc::io spdlog::spdlog)

rigloc_library(localizer SOURCES localizer.cc batch_pipeline.cc camera_check.cc localizer_flags.cc strategies.cc tiled_localizer.cc DEPS rigloc::matching rigloc::pose rigloc::prior)

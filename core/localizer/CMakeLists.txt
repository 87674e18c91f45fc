rigloc_library(localizer SOURCES localizer.cc camera_check.cc localizer_flags.cc DEPS rigloc::matching rigloc::pose rigloc::prior)

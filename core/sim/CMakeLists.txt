rigloc_library(sim SOURCES city.cc road.cc world.cc DEPS rigloc::io)

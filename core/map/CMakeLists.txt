rigloc_library(map SOURCES map.cc map_file.cc map_builder.cc map_index.cc tiles.cc
               DEPS rigloc::io rigloc::vocabulary rigloc::pq)

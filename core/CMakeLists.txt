# One folder = one library; dependencies point one way (each library's CMakeLists.txt names
# its direct ones):
#   util <- geometry <- io;  util <- cluster <- vocabulary, pq
#   io, vocabulary, pq <- map <- matching;  map, geometry <- prior;  geometry <- pose
#   matching, pose, prior <- localizer;  io, pose, prior <- fusion (independent of the localizer)
#   io <- mapping (the COLMAP CLI), sim (synthetic worlds), eval (errors, tables, plots; and pose),
#     features (SIFT of camera images with OpenCV, for clients)
function(rigloc_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS" ${ARGN})
  add_library(rigloc_${name} ${ARG_SOURCES})
  add_library(rigloc::${name} ALIAS rigloc_${name})
  target_include_directories(rigloc_${name} PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(rigloc_${name} PUBLIC ${ARG_DEPS})
endfunction()

add_subdirectory(util)
add_subdirectory(geometry)
add_subdirectory(io)
add_subdirectory(cluster)
add_subdirectory(vocabulary)
add_subdirectory(pq)
add_subdirectory(map)
add_subdirectory(matching)
add_subdirectory(pose)
add_subdirectory(prior)
add_subdirectory(localizer)
add_subdirectory(fusion)
add_subdirectory(mapping)
add_subdirectory(sim)
add_subdirectory(eval)
add_subdirectory(features)

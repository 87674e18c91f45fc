# Fuzz targets (tests/fuzz/README.md). Every build runs each target's replay test (seeds, their
# prefixes and deterministic mutations, no libFuzzer needed); a clang build with
# -DRIGLOC_FUZZ=ON (scripts/fuzz.sh) also makes them libFuzzer binaries with ASan and UBSan.
add_library(rigloc_fuzz_support fuzz_support.cc)
target_include_directories(rigloc_fuzz_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_fuzz_support PUBLIC rigloc::sim rigloc::map)

set(RIGLOC_FUZZ_TARGETS
    "fuzz_map_file=rigloc::map"
    "fuzz_request=rigloc::service"
    "fuzz_colmap_model=rigloc::io"
    "fuzz_query_files=rigloc::io"
    "fuzz_session=rigloc::service"
    "fuzz_tile_index=rigloc::map")
foreach(entry ${RIGLOC_FUZZ_TARGETS})
  string(REPLACE "=" ";" parts ${entry})
  list(GET parts 0 name)
  list(GET parts 1 deps)
  add_executable(${name}_replay ${name}.cc replay_main.cc)
  target_link_libraries(${name}_replay PRIVATE rigloc_fuzz_support ${deps})
  # Inputs the fuzzer once crashed on (regressions/<target>/) are replayed too.
  file(GLOB regressions ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${name}/*)
  add_test(NAME ${name}_replay COMMAND ${name}_replay ${regressions})
  # The session target's 3000 mutations take about a minute: started first (rigloc_test's COST).
  if(name STREQUAL "fuzz_session")
    set_tests_properties(${name}_replay PROPERTIES COST 60)
  endif()
  if(RIGLOC_FUZZ)
    add_executable(${name} ${name}.cc)
    target_link_libraries(${name} PRIVATE rigloc_fuzz_support ${deps})
    target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  endif()
endforeach()

include(GoogleTest)

# The small test world is built once into ${PROJECT_BINARY_DIR}/test_cache and shared by the
# test processes (tests/test_support.cc); rebuilding any core library or the test support
# empties the cache.
set(RIGLOC_TEST_CACHE ${PROJECT_BINARY_DIR}/test_cache)

add_library(rigloc_test_support test_support.cc)
target_include_directories(rigloc_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_test_support PUBLIC rigloc::sim rigloc::map GTest::gtest)
add_custom_command(TARGET rigloc_test_support POST_BUILD
                   COMMAND ${CMAKE_COMMAND} -E rm -rf ${RIGLOC_TEST_CACHE})

function(rigloc_test name)
  cmake_parse_arguments(ARG "" "" "DEPS" ${ARGN})
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE rigloc_test_support GTest::gtest_main ${ARG_DEPS})
  target_compile_definitions(${name} PRIVATE RIGLOC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "RIGLOC_BIN_DIR=${PROJECT_BINARY_DIR}")
endfunction()

rigloc_test(camera_test)
rigloc_test(generalized_pose_test DEPS rigloc::pose)
rigloc_test(pq_test DEPS rigloc::pq)
rigloc_test(sim_test DEPS rigloc::sim)
rigloc_test(features_test DEPS rigloc::features)
rigloc_test(vocabulary_test DEPS rigloc::vocabulary)
# The kernel tests again with the vector kernels capped, so every kernel this CPU can run is
# checked (core/util/simd.h).
foreach(kernel avx2 sse2 portable)
  foreach(binary vocabulary_test pq_test)
    add_test(NAME ${binary}_${kernel} COMMAND ${binary})
    set_tests_properties(${binary}_${kernel} PROPERTIES ENVIRONMENT "RIGLOC_SIMD=${kernel}")
  endforeach()
endforeach()
rigloc_test(io_test DEPS rigloc::io)
rigloc_test(map_test DEPS rigloc::map)
rigloc_test(flags_test)
rigloc_test(util_test)
rigloc_test(batch_pipeline_test DEPS rigloc::localizer)
rigloc_test(localizer_test DEPS rigloc::localizer rigloc::eval)
rigloc_test(active_search_test DEPS rigloc::localizer rigloc::eval)
rigloc_test(prior_test DEPS rigloc::localizer rigloc::eval)
rigloc_test(fusion_test DEPS rigloc::fusion rigloc::eval)
rigloc_test(session_test DEPS rigloc::service)
# Server processes of a test's own (tests/server_process.h).
add_library(rigloc_server_process server_process.cc)
target_link_libraries(rigloc_server_process PUBLIC rigloc_test_support)
rigloc_test(real_images_test DEPS rigloc::mapping rigloc::localizer rigloc::eval rigloc_server_process)
add_dependencies(real_images_test rigloc rigloc-server rigloc-client)
rigloc_test(server_test DEPS rigloc::api rigloc::eval rigloc::credentials rigloc_reflection_proto
            rigloc_server_process)
add_dependencies(server_test rigloc-server rigloc-client)
rigloc_test(server_ops_test DEPS rigloc::api rigloc::map rigloc_server_process)
add_dependencies(server_ops_test rigloc-server rigloc-client)
rigloc_test(cli_test DEPS rigloc::eval)
add_dependencies(cli_test rigloc rigloc-server rigloc-client)
if(TARGET rigloc-bench)
  add_dependencies(cli_test rigloc-bench)
endif()

add_subdirectory(fuzz)

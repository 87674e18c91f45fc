include(GoogleTest)

# Helpers every test links (seeds, temp folders, commands; util and GoogleTest only), and the
# small test world (tests/test_world.h: simulator and map builder) for the tests that use it.
add_library(rigloc_test_support test_support.cc)
target_include_directories(rigloc_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_test_support PUBLIC rigloc::util GTest::gtest)
add_library(rigloc_test_world test_world.cc)
target_link_libraries(rigloc_test_world PUBLIC rigloc_test_support rigloc::sim rigloc::map)

# The small test world (and data made from it: test::CachedFolder) is built once into
# ${PROJECT_BINARY_DIR}/test_cache and shared by the test
# processes (tests/test_world.cc). It is made with the libraries below: when one of them (or the
# world's own code) is rebuilt, this target empties the cache before any test is built.
set(RIGLOC_TEST_CACHE ${PROJECT_BINARY_DIR}/test_cache)
set(RIGLOC_TEST_CACHE_STAMP ${CMAKE_CURRENT_BINARY_DIR}/test_cache.stamp)
add_custom_command(
  OUTPUT ${RIGLOC_TEST_CACHE_STAMP}
  COMMAND ${CMAKE_COMMAND} -E rm -rf ${RIGLOC_TEST_CACHE}
  COMMAND ${CMAKE_COMMAND} -E touch ${RIGLOC_TEST_CACHE_STAMP}
  DEPENDS rigloc_util rigloc_geometry rigloc_io rigloc_cluster rigloc_vocabulary rigloc_pq
          rigloc_map rigloc_sim rigloc_test_world
  COMMENT "Test data: a library it is made with changed, emptying ${RIGLOC_TEST_CACHE}")
add_custom_target(rigloc_test_cache ALL DEPENDS ${RIGLOC_TEST_CACHE_STAMP})

# rigloc_test(name [WORLD] [COST seconds] DEPS libs...): a test links the helpers, the libraries
# it tests, and the small world only when it says WORLD. COST: about how long its longest tests
# take; without a previous run's timings (a fresh clone) ctest starts the costliest first, so a
# long test does not run alone at the end while the other core idles.
function(rigloc_test name)
  cmake_parse_arguments(ARG "WORLD" "COST" "DEPS" ${ARGN})
  if(NOT ARG_COST)
    set(ARG_COST 0)
  endif()
  add_executable(${name} ${name}.cc)
  target_link_libraries(${name} PRIVATE rigloc_test_support GTest::gtest_main ${ARG_DEPS})
  if(ARG_WORLD)
    target_link_libraries(${name} PRIVATE rigloc_test_world)
    add_dependencies(${name} rigloc_test_cache)
  endif()
  target_compile_definitions(${name} PRIVATE RIGLOC_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
                       PROPERTIES ENVIRONMENT "RIGLOC_BIN_DIR=${PROJECT_BINARY_DIR}" COST ${ARG_COST})
endfunction()

rigloc_test(camera_test DEPS rigloc::geometry)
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
rigloc_test(mapping_test DEPS rigloc::mapping)
rigloc_test(api_convert_test DEPS rigloc::api)
rigloc_test(canvas_test DEPS rigloc::eval)
rigloc_test(map_test WORLD DEPS rigloc::map)
rigloc_test(flags_test)
rigloc_test(util_test)
rigloc_test(batch_pipeline_test DEPS rigloc::localizer)
rigloc_test(localizer_test WORLD DEPS rigloc::localizer rigloc::eval)
rigloc_test(active_search_test WORLD DEPS rigloc::localizer rigloc::eval)
rigloc_test(prior_test WORLD DEPS rigloc::localizer rigloc::eval)
rigloc_test(tiles_test COST 15 DEPS rigloc::localizer rigloc::sim)
# Constructed rigs (tests/test_rigs.h).
add_library(rigloc_test_rigs test_rigs.cc)
target_include_directories(rigloc_test_rigs PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_test_rigs PUBLIC rigloc::geometry)
rigloc_test(fusion_test DEPS rigloc::fusion rigloc::eval rigloc_test_rigs)
# A redis-server of a test's own (tests/redis_process.h), for the session store's tests.
add_library(rigloc_redis_process redis_process.cc)
target_link_libraries(rigloc_redis_process PUBLIC rigloc_test_support GTest::gtest ${HIREDIS_LIBRARIES})
rigloc_test(metrics_http_test DEPS rigloc::service)
rigloc_test(session_test WORLD DEPS rigloc::service rigloc_redis_process)
rigloc_test(session_store_test DEPS rigloc::service rigloc_redis_process rigloc_test_rigs)
# Server processes of a test's own (tests/server_process.h).
add_library(rigloc_server_process server_process.cc)
target_link_libraries(rigloc_server_process PUBLIC rigloc_test_world)
rigloc_test(real_images_test WORLD COST 50 DEPS rigloc::mapping rigloc::localizer rigloc::eval rigloc_server_process)
add_dependencies(real_images_test rigloc rigloc-server rigloc-client)
rigloc_test(server_test WORLD COST 20 DEPS rigloc::api rigloc::eval rigloc::credentials rigloc_reflection_proto
            rigloc_server_process)
add_dependencies(server_test rigloc-server rigloc-client)
rigloc_test(server_ops_test WORLD COST 30 DEPS rigloc::api rigloc::map rigloc_server_process rigloc_redis_process)
add_dependencies(server_ops_test rigloc-server rigloc-client rigloc-health)
rigloc_test(cli_test WORLD DEPS rigloc::eval)
add_dependencies(cli_test rigloc rigloc-server rigloc-client rigloc-health)
if(TARGET rigloc-bench)
  add_dependencies(cli_test rigloc-bench)
endif()

# The Kubernetes manifests checked offline against the images and the proxy's configuration
# (deploy/kube.sh check: the rules, with self-checks on broken copies; haproxy -c as Kubernetes
# sets the proxy's environment), and deploy/kube.sh secrets making what they take from Secrets.
find_program(RIGLOC_PYTHON3 python3)
if(RIGLOC_PYTHON3)
  add_test(NAME deploy_manifests COMMAND ${PROJECT_SOURCE_DIR}/deploy/kube.sh check)
  add_test(NAME deploy_secrets COMMAND ${CMAKE_COMMAND} -E env RIGLOC_BUILD_DIR=${PROJECT_BINARY_DIR}
           ${PROJECT_SOURCE_DIR}/tests/deploy_secrets_test.sh ${PROJECT_SOURCE_DIR})
endif()

add_subdirectory(fuzz)

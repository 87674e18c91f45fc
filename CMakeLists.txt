cmake_minimum_required(VERSION 3.22)
project(rigloc VERSION 0.1.0 LANGUAGES CXX)

# Release by default: the tools, the server and the benchmarks are meant to be measured.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

# No -march=native: Eigen types cross into Debian's OpenGV and Ceres, which are built for
# baseline x86-64. Different vectorization flags change Eigen's alignment and crash at run time.
add_compile_options(-Wall -Wextra -Wno-unused-parameter)

option(RIGLOC_BUILD_TESTS "Build the tests" ON)
option(RIGLOC_BUILD_BENCH "Build the benchmarks" ON)
# Fuzzing build (scripts/fuzz.sh, tests/fuzz/README.md): clang, every file instrumented for
# libFuzzer with AddressSanitizer and UndefinedBehaviorSanitizer; checksums are not enforced.
option(RIGLOC_FUZZ "Build the libFuzzer targets (clang)" OFF)
if(RIGLOC_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "RIGLOC_FUZZ needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer -g -DFUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION)
  add_link_options(-fsanitize=address,undefined)
endif()

# ThreadSanitizer build of the concurrent parts' tests (scripts/test.sh builds util_test,
# session_test, server_test and the server and client they run into build-tsan/ and runs them).
option(RIGLOC_TSAN "Build with ThreadSanitizer (clang)" OFF)
if(RIGLOC_TSAN)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "RIGLOC_TSAN needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer -g1)
  add_link_options(-fsanitize=thread)
endif()

include(cmake/RiglocDependencies.cmake)

add_subdirectory(proto)
add_subdirectory(core)
add_subdirectory(server)
add_subdirectory(client)
add_subdirectory(tools/rigloc)
if(RIGLOC_BUILD_BENCH)
  add_subdirectory(bench)
endif()
if(RIGLOC_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# Seeded benchmark worlds, shared by the benchmarks.
add_library(rigloc_bench_workloads workloads.cc)
target_include_directories(rigloc_bench_workloads PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc_bench_workloads PUBLIC rigloc::sim rigloc::map)

# End-to-end benchmark: all localization modes on the same frames of seeded worlds, one table.
add_executable(rigloc-bench rigloc_bench.cc)
target_link_libraries(rigloc-bench PRIVATE rigloc_bench_workloads rigloc::localizer rigloc::eval)

# Sessions and fusion: ATE/RPE, window optimization and VIO update times, one table.
add_executable(rigloc-fusion-bench fusion_bench.cc)
target_link_libraries(rigloc-fusion-bench PRIVATE rigloc_bench_workloads rigloc::service rigloc::eval)

# Kernels (Google Benchmark): word assignment, PQ scans, minimal solvers.
add_executable(rigloc-kernels kernels_benchmark.cc)
target_include_directories(rigloc-kernels PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(rigloc-kernels PRIVATE rigloc::sim rigloc::localizer rigloc::fusion benchmark::benchmark)

# Real images (Strecha scenes) through COLMAP, with COLMAP's own registration side by side.
add_executable(rigloc-real-bench real_bench.cc)
target_link_libraries(rigloc-real-bench PRIVATE rigloc::mapping rigloc::localizer rigloc::eval rigloc::features)

# City scale (issue 18): cities of growing size as tile directories, one row per city.
add_executable(rigloc-scale-bench scale_bench.cc)
target_link_libraries(rigloc-scale-bench PRIVATE rigloc::localizer rigloc::eval)

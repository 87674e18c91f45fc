rigloc_library(util SOURCES allocator.cc commands.cc crc32.cc executor.cc flags.cc simd.cc statistics.cc strings.cc parallel.cc process.cc progress.cc logging.cc
               DEPS spdlog::spdlog Threads::Threads ZLIB::ZLIB CLI11::CLI11 TBB::tbb)

// Shared test helpers: seeds derived from the test name (printed, so a failure reproduces), temp
// folders, child commands, InputError checks. Links only util and GoogleTest; the small synthetic
// world is in tests/test_world.h.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <string>
#include <vector>

#include "core/util/error.h"

namespace rigloc::test {

// Seed from the current test's full name; printed to the test log.
uint64_t TestSeed();

// A fresh folder under the system temp dir, removed at process exit.
std::string MakeTempDir(const std::string& tag);

// Folder of the built executables (RIGLOC_BIN_DIR, set by CTest).
std::string BinDir();

// How much slower than a release build this build runs (RIGLOC_TEST_SLOWDOWN, default 1; the
// ThreadSanitizer run sets 10): tests that replay at a multiple of real time divide it by this,
// so that their accuracy bounds hold for the same work per frame.
double Slowdown();

// A TCP connection to 127.0.0.1:port: its socket, or -1 when it cannot connect.
int ConnectLoopback(int port);

// Runs a shell command; returns its exit code, stdout+stderr in *output.
int RunCommand(const std::string& command, std::string* output);

// Runs f and checks that it throws InputError whose message contains every fragment.
template <typename F>
void ExpectInputError(F&& f, const std::vector<std::string>& fragments) {
  try {
    f();
    FAIL() << "expected InputError";
  } catch (const InputError& error) {
    for (const auto& fragment : fragments)
      EXPECT_NE(std::string(error.what()).find(fragment), std::string::npos)
          << "'" << error.what() << "' lacks '" << fragment << "'";
  }
}


}  // namespace rigloc::test

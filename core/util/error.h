// Error tiers (see docs/ARCHITECTURE.md):
//  1. bad input (file, flag, request): throw InputError with a message that names the input, the
//     value and the rule it broke; callers at the edge turn it into a one-line error or a gRPC
//     status and keep running;
//  2. an expected failure ("no pose") is a value (a result struct with a reason);
//  3. a broken internal invariant is a bug: RIGLOC_ASSERT aborts.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>

namespace rigloc {

class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& message) : std::runtime_error(message) {}
};

// A program's main body: an InputError becomes one line "program: message" on stderr and exit
// code 2, the convention of every rigloc executable.
template <typename Body>
int RunReportingInputErrors(const char* program, Body&& body) {
  try {
    return body();
  } catch (const InputError& error) {
    std::cerr << program << ": " << error.what() << "\n";
    return 2;
  } catch (const std::filesystem::filesystem_error& error) {
    // A path the user gave that the file system refuses (permissions, a file where a folder
    // is needed, a full disk): one line too, not an abort.
    std::cerr << program << ": " << error.what() << "\n";
    return 2;
  }
}

namespace internal {
template <typename... Args>
std::string StrCat(const Args&... args) {
  std::ostringstream stream;
  (stream << ... << args);
  return stream.str();
}
[[noreturn]] inline void AssertFail(const char* expr, const char* file, int line) {
  std::fprintf(stderr, "rigloc internal error: %s failed at %s:%d\n", expr, file, line);
  std::abort();
}
}  // namespace internal

template <typename... Args>
[[noreturn]] void ThrowInputError(const Args&... args) {
  throw InputError(internal::StrCat(args...));
}

}  // namespace rigloc

// User-input check: throws InputError with the streamed message.
#define RIGLOC_CHECK_INPUT(cond, ...)                  \
  do {                                                 \
    if (!(cond)) ::rigloc::ThrowInputError(__VA_ARGS__); \
  } while (0)

// Internal invariant: aborts (never used for user data).
#define RIGLOC_ASSERT(cond) \
  do {                      \
    if (!(cond)) ::rigloc::internal::AssertFail(#cond, __FILE__, __LINE__); \
  } while (0)

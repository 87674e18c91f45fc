#!/usr/bin/env bash
# Builds rigloc and runs the whole test suite (the README's second command; .ci/run calls it):
# the release build's tests, then the concurrent parts' tests (util_test, session_test,
# session_store_test, server_test, server_ops_test with the server and client they start, and metrics_http_test) again under
# ThreadSanitizer, in a clang
# build of their own (build-tsan/), reading the release build's test world.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/build.sh"
cd "$root/build"
ctest --output-on-failure -j"$(nproc)" --timeout 600

echo "== ThreadSanitizer: util_test, batch_pipeline_test, session_test, session_store_test, server_test, server_ops_test, metrics_http_test (build-tsan/)"
if ! command -v clang++-14 >/dev/null || ! ls /usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.tsan-x86_64.a >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends clang-14 libclang-rt-14-dev
fi
tsan="$root/build-tsan"
cmake -S "$root" -B "$tsan" -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_COMPILER=clang++-14 \
      -DRIGLOC_TSAN=ON -DRIGLOC_BUILD_BENCH=OFF >/dev/null
cmake --build "$tsan" -j"$(nproc)" --target util_test batch_pipeline_test session_test session_store_test server_test server_ops_test metrics_http_test \
      rigloc-server rigloc-client
cd "$tsan"
# halt_on_error: a report fails the test (in a server or client the tests start, its exit code).
export TSAN_OPTIONS="halt_on_error=1 second_deadlock_stack=1 suppressions=$root/tests/tsan.supp"
export RIGLOC_TEST_CACHE="$root/build/test_cache"
export RIGLOC_TEST_SLOWDOWN=10  # replays at a multiple of real time slow down to match
ctest --output-on-failure -j"$(nproc)" --timeout 900 \
      -R '^(MetricsHttpTest|BatchPipelineTest|PooledParallelForTest|StrandTest|WorkerPoolTest|RateLimiterTest|EscapeForLogTest|SessionTest|SessionSinkTest|SessionIdTest|SessionOptionsTest|SessionMapChangeTest|SessionSnapshotTest|SessionStoreTest|ServerTest|ServerOpsTest)\.'

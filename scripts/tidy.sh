#!/usr/bin/env bash
# Runs clang-tidy (Debian's clang-tidy-14) with the project's .clang-tidy over every production
# source file, using the release build's compile_commands.json (scripts/build.sh makes it).
# Exits non-zero on any finding. About 3 minutes on 2 cores.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
build="${RIGLOC_BUILD_DIR:-$root/build}"
command -v clang-tidy-14 >/dev/null || { echo "tidy: clang-tidy-14 is missing (apt-get install clang-tidy-14)" >&2; exit 1; }
[ -f "$build/compile_commands.json" ] || { echo "tidy: no $build/compile_commands.json: run scripts/build.sh first" >&2; exit 1; }
cd "$root"
log="$(mktemp)"
status=0
ls core/*/*.cc server/*.cc client/*.cc tools/*/*.cc proto/*.cc bench/*.cc |
  xargs -P"$(nproc)" -n8 clang-tidy-14 -p "$build" --quiet >"$log" 2>&1 || status=$?
if grep -E "(warning|error): " "$log"; then
  echo "tidy: findings above (full output: $log)" >&2
  exit 1
fi
[ "$status" -eq 0 ] || { echo "tidy: clang-tidy failed (output: $log)" >&2; exit 1; }
rm -f "$log"
echo "tidy: no findings"

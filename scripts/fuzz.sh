#!/usr/bin/env bash
# Fuzzes rigloc's input readers with libFuzzer, AddressSanitizer and UndefinedBehaviorSanitizer
# (tests/fuzz/README.md): builds the targets with clang into build-fuzz/, seeds each from its
# valid inputs, runs each for SECONDS (default 60) and prints one line per target. Crashes are
# kept in out/fuzz/<target>/crashes/; the corpora grow in out/fuzz/<target>/corpus/.
#
#   scripts/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
seconds="${1:-60}"
[[ "$seconds" =~ ^[0-9]+$ ]] || { echo "fuzz: SECONDS must be a whole number, got '$seconds'" >&2; exit 2; }
shift || true
all=(fuzz_map_file fuzz_request fuzz_session fuzz_colmap_model fuzz_query_files fuzz_tile_index)
targets=("${@:-${all[@]}}")
for target in "${targets[@]}"; do
  [[ " ${all[*]} " == *" $target "* ]] || { echo "fuzz: unknown target '$target' (${all[*]})" >&2; exit 2; }
done

"$root/scripts/install_deps.sh" --no-colmap
if ! command -v clang++-14 >/dev/null || ! ls /usr/lib/llvm-14/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get install -y -q --no-install-recommends clang-14 libclang-rt-14-dev
fi

build="$root/build-fuzz"
cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++-14 \
      -DRIGLOC_FUZZ=ON -DRIGLOC_BUILD_BENCH=OFF >/dev/null
cmake --build "$build" -j"$(nproc)" --target "${targets[@]}" $(printf '%s_replay ' "${targets[@]}")

printf '\n%-20s %8s %10s %8s %8s  %s\n' target seconds execs corpus crashes result
status=0
for target in "${targets[@]}"; do
  dir="$root/out/fuzz/$target"
  mkdir -p "$dir/corpus" "$dir/crashes"
  "$build/tests/fuzz/${target}_replay" --write-seeds "$dir/corpus" >/dev/null
  # The inputs that once crashed, under the sanitizers, before any fuzzing.
  regressions=("$root/tests/fuzz/regressions/$target"/*)
  [ -e "${regressions[0]}" ] || regressions=()
  "$build/tests/fuzz/${target}_replay" --mutations 0 "${regressions[@]}" >"$dir/replay.log" 2>&1 ||
    { echo "fuzz: $target fails on its seeds or regressions (out/fuzz/$target/replay.log)" >&2; status=1; continue; }
  log="$dir/last.log"
  set +e
  (cd "$dir" && "$build/tests/fuzz/$target" corpus -max_total_time="$seconds" -max_len=262144 \
      -rss_limit_mb=4096 -timeout=20 -print_final_stats=1 -artifact_prefix=crashes/ >"$log" 2>&1)
  code=$?
  set -e
  execs=$(grep -m1 'stat::number_of_executed_units' "$log" | awk '{print $2}')
  crashes=$(find "$dir/crashes" -type f | wc -l)
  result="ok"
  if [ $code -ne 0 ]; then result="FAILED (exit $code): $(grep -m1 -E 'ERROR|SUMMARY' "$log" || true)"; status=1; fi
  printf '%-20s %8s %10s %8s %8s  %s\n' "$target" "$seconds" "${execs:-?}" \
         "$(find "$dir/corpus" -type f | wc -l)" "$crashes" "$result"
done
echo "logs: out/fuzz/<target>/last.log"
exit $status

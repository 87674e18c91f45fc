#!/usr/bin/env bash
# Prints the Debian packages that hold the shared libraries the given executables load directly
# (their ELF NEEDED entries), one per line, sorted: what a runtime image installs for them (apt
# brings what those libraries need in turn). The container build uses it, so that the image's
# package list follows the binaries instead of a hand-kept list.
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: runtime_packages.sh EXECUTABLE..." >&2; exit 2; }
for binary in "$@"; do
  [ -x "$binary" ] || { echo "runtime_packages: '$binary' is not an executable" >&2; exit 2; }
done
needed=$(for binary in "$@"; do objdump -p "$binary" | awk '$1 == "NEEDED" {print $2}'; done | sort -u)
cache=$(ldconfig -p)
for library in $needed; do
  # The first entry of the cache for this name (the native one comes first).
  path=$(awk -v lib="$library" '$1 == lib && !found {print $NF; found = 1}' <<< "$cache")
  [ -n "$path" ] || { echo "runtime_packages: no installed library '$library'" >&2; exit 1; }
  real=$(readlink -f "$path")
  package=$(dpkg -S "$path" 2>/dev/null || dpkg -S "$real" 2>/dev/null) ||
    { echo "runtime_packages: no package holds '$path'" >&2; exit 1; }
  echo "${package%%:*}"
done | sort -u

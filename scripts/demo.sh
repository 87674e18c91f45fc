#!/usr/bin/env bash
# The rigloc demo (the README's first command): builds rigloc, generates the default synthetic
# world (a ~1 km road loop, 4-camera rig), builds its map, starts rigloc-server on loopback,
# replays the `sunny` and `overcast` query traversals through rigloc-client (overcast a second
# time with its GPS priors), evaluates them (tables, CSV, trajectory plots), then streams the
# overcast traversal as a vehicle session (frames, 30 Hz VIO, GPS) and evaluates the fused
# trajectory against localization alone and VIO alone (ATE/RPE, plot); then stops the server.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${RIGLOC_DEMO_OUT:-$root/out/demo}"
bin="$root/build"

"$root/scripts/build.sh" > "$root/build.log" 2>&1 || { tail -40 "$root/build.log"; exit 1; }
echo "== built rigloc (log: build.log)"
mkdir -p "$out"

echo "== 1/5 simulating the demo world into $out/world"
"$bin/tools/rigloc/rigloc" sim --out "$out/world"

echo "== 2/5 building the map $out/map.rlm"
"$bin/tools/rigloc/rigloc" map build --model "$out/world/map/sparse" \
  --database "$out/world/map/database.db" --out "$out/map.rlm" \
  --geo-origin "$out/world/map/geo_origin.txt"

echo "== 3/5 starting rigloc-server on loopback (plaintext: --insecure)"
rm -f "$out/server.port"
# Plaintext on loopback (--insecure); a fleet server runs with --tls-cert/--tls-key and --tokens.
"$bin/server/rigloc-server" --map "$out/map.rlm" --listen 127.0.0.1:0 --insecure \
  --port-file "$out/server.port" > "$out/server.log" 2>&1 &
server_pid=$!
trap 'kill $server_pid 2>/dev/null || true; wait $server_pid 2>/dev/null || true' EXIT
for _ in $(seq 1 300); do
  [ -s "$out/server.port" ] && break
  kill -0 $server_pid 2>/dev/null || { cat "$out/server.log"; exit 1; }
  sleep 0.1
done
address="127.0.0.1:$(cat "$out/server.port")"
"$bin/client/rigloc-client" health --server "$address"
"$bin/client/rigloc-client" map-info --server "$address" | head -6

echo "== 4/5 replaying the query traversals through the client"
tables=()
for run in sunny overcast overcast+prior; do
  condition="${run%+prior}"
  prior_flag=""
  [ "$run" != "$condition" ] && prior_flag="--prior"
  "$bin/client/rigloc-client" replay --server "$address" --query "$out/world/queries/$condition" \
    --out-poses "$out/$run.tum" --out-stats "$out/$run.csv" $prior_flag
  tables+=("$("$bin/tools/rigloc/rigloc" eval --groundtruth "$out/world/queries/$condition/groundtruth.txt" \
    --estimate "$out/$run.tum" --stats "$out/$run.csv" --name "$run" \
    --out-dir "$out/eval" | head -2)")
done

echo "== 5/5 streaming overcast as a vehicle session (10x real time): frames, VIO, GPS"
"$bin/client/rigloc-client" session --server "$address" --vehicle demo-car \
  --query "$out/world/queries/overcast" --out-dir "$out/session" > "$out/session.log"
session_report="$(cat "$out/session.log")"
fusion_table="$("$bin/tools/rigloc/rigloc" eval fusion \
  --groundtruth "$out/world/queries/overcast/groundtruth_vio.txt" --fused "$out/session/fused.tum" \
  --localization "$out/session/localization.tum" --vio "$out/world/queries/overcast/vio.txt" \
  --covariance "$out/session/fused_covariance.txt" --name overcast_session --out-dir "$out/eval")"

kill $server_pid; wait $server_pid 2>/dev/null || true; trap - EXIT
echo
echo "== results (percent of frames within the paper's error classes; runtime from the start of"
echo "   matching to a pose or a failure, as reported by the server)"
printf '%s\n' "${tables[0]}"
printf '%s\n' "${tables[1]}" | tail -1
printf '%s\n' "${tables[2]}" | tail -1
echo
echo
echo "== streaming session (overcast): the server's fused poses at every VIO update"
printf '%s\n' "$session_report" | grep -v '^wrote'
printf '%s\n' "$fusion_table" | grep -v '^wrote'
echo
echo "plots: $out/eval/{sunny,overcast,overcast+prior}_trajectory.png, $out/eval/overcast_session_{trajectories,calibration}.png (and .svg)"

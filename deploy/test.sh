#!/usr/bin/env bash
# The scale-out test (issue 19; docs/BENCHMARKS.md, "Scale-out"), on loopback: a redis-server,
# N rigloc-server replicas sharing it as their session store (--session-store), HAProxy in front
# (deploy/haproxy.cfg: consistent hash on x-vehicle-id, gRPC health checks), and a fleet of
# rigloc-client vehicles streaming the demo traversal in real time through the proxy. Phases:
#   kill     SIGKILL of the replica holding the most vehicles, mid-drive: its vehicles reconnect
#            through the proxy and resume from the store on the others;
#   rolling  every replica in turn: SIGTERM (drain), exit, start again, serving again;
#   add      a replica added under load (HAProxy reloaded with it) takes new vehicles.
# Per phase it prints vehicles, failed vehicles, session errors, reconnects, resume time p50 /
# max, frames without a result and the fused ATE before / after, and exits non-zero when a rule
# fails: no failed vehicle and no session error in any phase, resume max <= 2 s and fused ATE
# after <= before + 0.05 m in the kill phase, sessions opened on the added replica. The last
# line is a one-line summary.
#
# The replicas run as processes of the host's build, or with --containers as containers of the
# server image (deploy/podman.sh build; RIGLOC_IMAGE, default rigloc:dev) on the host network,
# killed with `podman kill --signal KILL` and drained with `podman stop`. Either way HAProxy
# checks each replica's plaintext health port (--health-listen), as on Kubernetes.
#
# Usage: deploy/test.sh [--vehicles 60] [--replicas 3] [--frames 60] [--containers]
# Needs: a build (scripts/build.sh; RIGLOC_BUILD_DIR to use another) for the fleet's clients,
# Debian's redis-server and haproxy (scripts/install_deps.sh installs both), podman with the
# image for --containers, and the demo's world and map (out/demo, made here with rigloc sim and
# rigloc map build when missing). Output: out/deploy/ (RIGLOC_DEPLOY_OUT). RIGLOC_PODMAN and
# RIGLOC_RUN_FLAGS as for deploy/podman.sh.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${RIGLOC_BUILD_DIR:-$root/build}"
out="${RIGLOC_DEPLOY_OUT:-$root/out/deploy}"
vehicles=60 replicas=3 frames=60 containers=false
while [ $# -gt 0 ]; do
  case "$1" in
    --containers) containers=true; shift ;;
    --vehicles) vehicles="$2"; shift 2 ;;
    --replicas) replicas="$2"; shift 2 ;;
    --frames) frames="$2"; shift 2 ;;
    -h|--help) sed -n '2,29p' "$0"; exit 0 ;;
    *) echo "deploy/test.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
  esac
done
for value in "$vehicles" "$replicas" "$frames"; do
  [[ "$value" =~ ^[0-9]+$ ]] || { echo "deploy/test.sh: '$value' is not a count" >&2; exit 2; }
done
[ "$replicas" -ge 2 ] || { echo "deploy/test.sh: --replicas must be >= 2 (a replica is killed)" >&2; exit 2; }
for tool in redis-server haproxy; do
  command -v "$tool" >/dev/null || { echo "deploy/test.sh: $tool is missing (scripts/install_deps.sh installs it)" >&2; exit 1; }
done
read -r -a podman <<< "${RIGLOC_PODMAN:-podman}"
read -r -a run_flags <<< "${RIGLOC_RUN_FLAGS:-}"
image="${RIGLOC_IMAGE:-rigloc:dev}"
if $containers; then
  command -v "${podman[0]}" >/dev/null || { echo "deploy/test.sh: --containers needs podman" >&2; exit 1; }
  "${podman[@]}" image exists "$image" ||
    { echo "deploy/test.sh: no image $image: run deploy/podman.sh build (or set RIGLOC_IMAGE)" >&2; exit 1; }
fi
for program in server/rigloc-server client/rigloc-client tools/rigloc/rigloc; do
  [ -x "$bin/$program" ] || { echo "deploy/test.sh: $bin/$program is missing: run scripts/build.sh (or set RIGLOC_BUILD_DIR)" >&2; exit 1; }
done
server="$bin/server/rigloc-server" client="$bin/client/rigloc-client"
demo="$root/out/demo"
query="$demo/world/queries/sunny"
if [ ! -s "$demo/map.rlm" ] || [ ! -d "$query" ]; then
  echo "== making the demo world and map in $demo (once)"
  mkdir -p "$demo"
  "$bin/tools/rigloc/rigloc" sim --out "$demo/world"
  "$bin/tools/rigloc/rigloc" map build --model "$demo/world/map/sparse" --database "$demo/world/map/database.db" \
    --out "$demo/map.rlm" --geo-origin "$demo/world/map/geo_origin.txt"
fi
rm -rf "$out" && mkdir -p "$out"

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
pids=()
container_prefix="rigloc-deploy-$$"
cleanup() {
  for pid in "${pids[@]}"; do kill -9 "$pid" 2>/dev/null || true; done
  if $containers; then
    for name in $("${podman[@]}" ps -a --format '{{.Names}}' | grep "^$container_prefix-" || true); do
      "${podman[@]}" logs "$name" >> "$out/${name#"$container_prefix-"}.log" 2>&1 || true
      "${podman[@]}" rm -f "$name" > /dev/null 2>&1 || true
    done
  fi
  wait 2>/dev/null || true
}
trap cleanup EXIT

redis_port=$(free_port)
redis-server --port "$redis_port" --bind 127.0.0.1 --save "" --appendonly no --logfile "$out/redis.log" &
pids+=($!)

declare -a replica_port replica_health replica_pid
start_replica() {  # index
  local i=$1
  [ -n "${replica_port[$i]:-}" ] || replica_port[$i]=$(free_port)
  [ -n "${replica_health[$i]:-}" ] || replica_health[$i]=$(free_port)
  local flags=(--insecure --listen "127.0.0.1:${replica_port[$i]}" --health-listen "127.0.0.1:${replica_health[$i]}"
               --session-store "redis://127.0.0.1:$redis_port" --replica-id "replica-$i")
  if $containers; then
    local name="$container_prefix-replica-$i"
    "${podman[@]}" rm -f "$name" > /dev/null 2>&1 || true
    "${podman[@]}" run -d --name "$name" --network host "${run_flags[@]}" -v "$demo:/maps:ro" "$image" \
      --map /maps/map.rlm "${flags[@]}" > /dev/null
    wait_serving "127.0.0.1:${replica_port[$i]}" 30 && return 0
    "${podman[@]}" logs "$name" 2>&1 | tail -20
    echo "replica-$i (container $name) did not start" >&2; return 1
  fi
  rm -f "$out/replica-$i.port"
  "$server" --map "$demo/map.rlm" "${flags[@]}" --port-file "$out/replica-$i.port" >> "$out/replica-$i.log" 2>&1 &
  replica_pid[$i]=$!
  pids+=($!)
  for _ in $(seq 1 300); do
    [ -s "$out/replica-$i.port" ] && return 0
    kill -0 "${replica_pid[$i]}" 2>/dev/null || { tail -20 "$out/replica-$i.log"; return 1; }
    sleep 0.1
  done
  echo "replica-$i did not start" >&2; return 1
}
kill_replica() {  # index: SIGKILL, and wait for its end
  local i=$1
  if $containers; then
    "${podman[@]}" kill --signal KILL "$container_prefix-replica-$i" > /dev/null
    "${podman[@]}" wait "$container_prefix-replica-$i" > /dev/null || true
    "${podman[@]}" logs "$container_prefix-replica-$i" >> "$out/replica-$i.log" 2>&1 || true
  else
    kill -9 "${replica_pid[$i]}"
    wait "${replica_pid[$i]}" 2>/dev/null || true
  fi
}
stop_replica() {  # index: SIGTERM (drain); fails when it exits non-zero
  local i=$1
  if $containers; then
    local name="$container_prefix-replica-$i" code
    "${podman[@]}" stop -t 30 "$name" > /dev/null
    "${podman[@]}" logs "$name" >> "$out/replica-$i.log" 2>&1 || true
    code=$("${podman[@]}" inspect "$name" --format '{{.State.ExitCode}}')
    [ "$code" = 0 ]
  else
    kill -TERM "${replica_pid[$i]}"
    wait "${replica_pid[$i]}"
  fi
}
proxy_port=$(free_port)
write_proxy_config() {  # number of replicas in it
  cp "$root/deploy/haproxy.cfg" "$out/haproxy.cfg"
  for i in $(seq 0 $(($1 - 1))); do
    echo "  server replica-$i 127.0.0.1:${replica_port[$i]} proto h2 check port ${replica_health[$i]} inter 250ms fall 1 rise 2" >> "$out/haproxy.cfg"
  done
}
start_proxy() {  # extra haproxy arguments (a soft reload: -sf PID)
  RIGLOC_PROXY_LISTEN="127.0.0.1:$proxy_port" haproxy -db -f "$out/haproxy.cfg" -p "$out/haproxy.pid" "$@" \
    >> "$out/haproxy.log" 2>&1 &
  pids+=($!)
  proxy_pid=$!
}
proxy="127.0.0.1:$proxy_port"
stat_of() {  # replica index, ServerStats field (a top-level number)
  "$client" stats --server "127.0.0.1:${replica_port[$1]}" --timeout 3 2>/dev/null |
    sed -n "s/^ *\"$2\": \"\\{0,1\\}\\([0-9.]*\\)\"\\{0,1\\},\\{0,1\\}$/\\1/p" | head -1
}
wait_serving() {  # address, seconds
  for _ in $(seq 1 $(($2 * 10))); do
    "$client" health --server "$1" --timeout 1 >/dev/null 2>&1 && return 0
    sleep 0.1
  done
  return 1
}

echo "== redis-server on $redis_port, $replicas replicas ($($containers && echo "containers of $image" || echo processes)), HAProxy on $proxy_port (logs: $out)"
for i in $(seq 0 $((replicas - 1))); do start_replica "$i"; done
write_proxy_config "$replicas"
start_proxy
wait_serving "$proxy" 20 || { echo "the proxy does not answer health" >&2; tail -20 "$out/haproxy.log"; exit 1; }
sleep 1  # every replica's check passed twice

failures=()
fleet() {  # phase name, vehicles: the load test through the proxy, in the background
  "$client" load --server "$proxy" --query "$query" --vehicles "$2" --speed 1 --max-frames "$frames" \
    --linger 2 > "$out/$1.txt" 2> "$out/$1.log" &
  fleet_pid=$!
}
# The row's figures from the load table and its failover line.
report() {  # phase name
  local file="$out/$1.txt" row failover
  row=$(awk '$2 ~ /^[0-9]+$/ && $3 == "|" {print; exit}' "$file")
  failover=$(grep "failover:" "$file" || true)
  local v failed
  v=$(echo "$row" | awk '{print $1}'); failed=$(echo "$row" | awk '{print $2}')
  local errors=0 reconnects=0 resume50=nan resumemax=nan lost ate_before=nan ate_after=nan
  lost=$(echo "$row" | awk '{print $4 - $5}')
  if [ -n "$failover" ]; then
    reconnects=$(echo "$failover" | sed -n 's/.*(\([0-9]*\) reconnects.*/\1/p')
    errors=$(echo "$failover" | sed -n 's/.* \([0-9]*\) session errors.*/\1/p')
    resume50=$(echo "$failover" | sed -n 's/.*resume p50 \([0-9.na]*\) .*/\1/p')
    resumemax=$(echo "$failover" | sed -n 's/.*resume p50 [0-9.na]* \/ max \([0-9.na]*\) s.*/\1/p')
    ate_before=$(echo "$failover" | sed -n 's/.*before \([0-9.na]*\) \/ after.*/\1/p')
    ate_after=$(echo "$failover" | sed -n 's/.*\/ after \([0-9.na]*\) m.*/\1/p')
  fi
  printf '%-8s vehicles %s, failed %s, errors %s, reconnects %s, resume p50 %s / max %s s, frames lost %s, fused ATE before %s / after %s m\n' \
    "$1" "$v" "$failed" "$errors" "$reconnects" "$resume50" "$resumemax" "$lost" "$ate_before" "$ate_after"
  eval "${1}_summary=\"$1: $v veh, $failed failed, $errors err, $reconnects reconn, resume max $resumemax s, ATE $ate_before/$ate_after m\""
  [ "$failed" = "0" ] || failures+=("$1: $failed vehicles failed")
  [ "$errors" = "0" ] || failures+=("$1: $errors session errors")
  if [ "$1" = kill ]; then
    [ "$reconnects" -gt 0 ] 2>/dev/null || failures+=("kill: no vehicle reconnected")
    awk -v m="$resumemax" 'BEGIN { exit !(m != "nan" && m <= 2.0) }' || failures+=("kill: resume max $resumemax s > 2 s")
    awk -v b="$ate_before" -v a="$ate_after" 'BEGIN { exit !(a != "nan" && a <= b + 0.05) }' ||
      failures+=("kill: fused ATE after $ate_after m > before $ate_before m + 0.05")
  fi
}

echo "== phase kill: $vehicles vehicles; the replica holding the most is killed (SIGKILL) mid-drive"
fleet kill "$vehicles"
sleep $((frames / 3 + 5))
victim=0 most=-1
for i in $(seq 0 $((replicas - 1))); do
  live=$(stat_of "$i" sessions_live); live=${live:-0}
  echo "   replica-$i holds $live sessions"
  [ "$live" -gt "$most" ] && { most=$live; victim=$i; }
done
kill_replica "$victim"
echo "   killed replica-$victim"
wait "$fleet_pid" || true
report kill
start_replica "$victim"
wait_serving "127.0.0.1:${replica_port[$victim]}" 20

echo "== phase rolling: every replica in turn drained (SIGTERM) and started again under load"
fleet rolling "$vehicles"
sleep 8
for i in $(seq 0 $((replicas - 1))); do
  stop_replica "$i" || { echo "replica-$i exited non-zero" >&2; failures+=("rolling: replica-$i exit code"); }
  start_replica "$i"
  wait_serving "127.0.0.1:${replica_port[$i]}" 20
  sleep 3
  echo "   replica-$i restarted"
done
wait "$fleet_pid" || true
report rolling

echo "== phase add: a replica added under load takes new vehicles"
fleet add "$vehicles"
sleep 8
added=$replicas
start_replica "$added"
write_proxy_config $((replicas + 1))
old_proxy=$proxy_pid
start_proxy -sf "$old_proxy"  # soft reload: the old process keeps its streams to their end
sleep 2
newcomers=$((vehicles / 3 > 20 ? vehicles / 3 : 20))  # >= 20: all missing the new quarter of the hash is 0.3 %
"$client" load --server "$proxy" --query "$query" --vehicles "$newcomers" --speed 1 --max-frames 20 --linger 2 \
  > "$out/add-new.txt" 2> "$out/add-new.log" &
new_pid=$!
sleep 6
opened=$(stat_of "$added" sessions_opened); opened=${opened:-0}
wait "$new_pid" || true
wait "$fleet_pid" || true
report add
echo "   the added replica-$added opened $opened of $newcomers new vehicles' sessions"
[ "$opened" -gt 0 ] 2>/dev/null || failures+=("add: the added replica took no vehicle")
new_failed=$(awk '$2 ~ /^[0-9]+$/ && $3 == "|" {print $2; exit}' "$out/add-new.txt")
[ "${new_failed:-1}" = "0" ] || failures+=("add: ${new_failed:-?} new vehicles failed")

status=PASS
[ ${#failures[@]} -eq 0 ] || { status=FAIL; printf 'rule failed: %s\n' "${failures[@]}"; }
echo "deploy/test.sh $status ($($containers && echo containers || echo processes)): $kill_summary; $rolling_summary; $add_summary; added replica took $opened/$newcomers new"
[ "$status" = PASS ]

#!/bin/sh
# Vocabulary size for a tiled city, on a sunny and an overcast traversal (issue 18;
# docs/BENCHMARKS.md, "Vocabulary size, measured on both conditions"). Simulates one city, builds
# its tiles once per vocabulary size, localizes both traversals against each with their GPS
# priors, and prints one line per (words, condition) from `rigloc eval`.
#   bench/city_vocabulary.sh [OUT_DIR [CITY [WORDS...]]]   (from the source tree, after the build)
set -eu
OUT=${1:-out/vocab10}
CITY=${2:-10x10}
[ $# -ge 2 ] && shift 2 || shift $#
WORDS=${*:-4096 8192 16384}
R=build/tools/rigloc/rigloc
[ -x $R ] || { echo "$R: not found (build first: cmake --build build)" >&2; exit 2; }
mkdir -p "$OUT"
echo "simulating the $CITY city into $OUT/world (log $OUT/sim.log)"
$R sim --out "$OUT/world" --city "$CITY" --block-size 150 --facade-density 0.6 --map-spacing 2 \
    --query-length 2000 --conditions sunny,overcast > "$OUT/sim.log" 2>&1
for w in $WORDS; do
  echo "building tiles with $w words (log $OUT/build_$w.log)"
  $R map build --model "$OUT/world/map/sparse" --database "$OUT/world/map/database.db" \
      --geo-origin "$OUT/world/map/geo_origin.txt" --out "$OUT/tiles_$w" --tile-size 500 --tile-margin 60 \
      --words "$w" > "$OUT/build_$w.log" 2>&1
done
echo " words condition  frames localized 2deg/0.25m 5deg/0.5m 10deg/5m 15deg/10m 20deg/20m med_rot med_pos_3d mean_ms median_ms p90_ms"
for w in $WORDS; do
  for c in sunny overcast; do
    Q="$OUT/world/queries/$c"
    $R localize --maps "$OUT/tiles_$w" --query "$Q" --prior "$Q/gps.txt" --out-poses "$OUT/p_${w}_$c.tum" \
        --out-stats "$OUT/s_${w}_$c.csv" > "$OUT/loc_${w}_$c.log" 2>&1
    $R eval --groundtruth "$Q/groundtruth.txt" --estimate "$OUT/p_${w}_$c.tum" --stats "$OUT/s_${w}_$c.csv" \
        > "$OUT/eval_${w}_$c.txt" 2>&1
    printf '%6s %-9s %s\n' "$w" "$c" "$(tail -1 "$OUT/eval_${w}_$c.txt" | cut -c25-)"
  done
done

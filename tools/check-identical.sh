#!/usr/bin/env bash
# Pure moves must not change a result. This runs every configs/*.toml through `sim` and
# through `run` (the process fleet, lockstep) at a fixed seed, a few variants of the
# symmetric world (extensions, noise, failures, crashes), and every experiments/*.toml study
# (`sweep --runs 1`, then `report`). It keeps trips.csv, trace.csv and summary.json
# (without its `timing` block) of each run, and runs.csv (without the `commit` column),
# report.md (without its commit and wall-time lines) and the figures of each study:
#
#   tools/check-identical.sh record OUT [BIN_DIR]   # run everything with BIN_DIR's binaries
#   tools/check-identical.sh compare A B            # byte-compare two recorded folders
#
# BIN_DIR defaults to target/release (build it with `cargo build --release --workspace --bins`).
# Runs are shortened where the full run would take minutes (the fleet runs at most 200 s,
# the 100 000-agent world runs 300 processes in `run`); the same flags are used on both sides.
set -euo pipefail
cd "$(dirname "$0")/.."

record() {
  local out=$1 bin=${2:-target/release}
  mkdir -p "$out"
  local seed=7
  for cfg in configs/*.toml; do
    local name
    name=$(basename "$cfg" .toml)
    local sim_flags=(--seed "$seed" --trace-every 10)
    local run_flags=(--seed "$seed" --trace-every 10 --duration 200)
    case "$name" in
      large-100k) sim_flags=(--seed "$seed" --trace-every 50 --duration 30)
                  run_flags=(--seed "$seed" --trace-every 10 --duration 30 --agents 300) ;;
      arena-1000) run_flags=(--seed "$seed" --trace-every 50 --duration 100) ;;
      *elisa3*)   run_flags=(--seed "$seed" --trace-every 10 --duration 100) ;;
    esac
    echo "== $name: sim ${sim_flags[*]}" >&2
    "$bin/orchestrator" sim "$cfg" "${sim_flags[@]}" --out "$out/$name.sim" > /dev/null
    echo "== $name: run ${run_flags[*]}" >&2
    "$bin/orchestrator" run "$cfg" "${run_flags[@]}" --out "$out/$name.run" > /dev/null
    for d in "$out/$name.sim" "$out/$name.run"; do
      strip_summary "$d"
    done
  done
  # variants of the symmetric world: the extensions, noise, listening buffer, failures
  local variants=(
    "switch-move|--set controller.switching=true --set controller.moving_beacons=true --set radio.sigma_w=0.1 --set radio.n_buf=5 --set failures.n_off=5"
    "double|--set controller.switching=true --set controller.double_update=\"mirrored\" --set radio.sigma_v=0.2"
    "extended|--set controller.random_turn=\"normal\" --set controller.stall_steps=20 --set controller.beacon_probability=0.5"
    "crash|--set failures.crash=[{at=60.0,count=5,respawn_after=30.0},{at=90.0,count=3,role=\"beacon\"}]"
  )
  for v in "${variants[@]}"; do
    local name=${v%%|*} flags
    read -r -a flags <<< "${v#*|}"
    echo "== symmetric/$name: ${flags[*]}" >&2
    "$bin/orchestrator" sim configs/symmetric.toml --seed "$seed" --trace-every 10 "${flags[@]}" --out "$out/symmetric-$name.sim" > /dev/null
    "$bin/orchestrator" run configs/symmetric.toml --seed "$seed" --trace-every 10 --duration 200 "${flags[@]}" --out "$out/symmetric-$name.run" > /dev/null
    for d in "$out/symmetric-$name.sim" "$out/symmetric-$name.run"; do
      strip_summary "$d"
    done
  done
  for study in experiments/*.toml; do
    local name
    name=$(basename "$study" .toml)
    echo "== study $name" >&2
    local d="$out/study-$name"
    "$bin/orchestrator" sweep "$study" --runs 1 --out "$d" > /dev/null 2>&1
    "$bin/orchestrator" report "$d" > /dev/null 2>&1
    python3 - "$d/runs.csv" <<'PY'
import csv, sys
p = sys.argv[1]
rows = list(csv.reader(open(p)))
drop = [i for i, h in enumerate(rows[0]) if h == "commit"]
with open(p + ".cmp", "w", newline="") as f:
    w = csv.writer(f)
    for r in rows:
        w.writerow([x for i, x in enumerate(r) if i not in drop])
PY
    grep -v -e 'commit `' -e 'wall time' "$d/report.md" | sed "s|$d|STUDY|g" > "$d/report.md.cmp"
    while IFS= read -r r; do
      strip_summary "$(dirname "$r")"
    done < <(find "$d/runs" -name summary.json 2>/dev/null)
    rm -f "$d/runs.csv" "$d/report.md" "$d/sweep.json" "$d/study.toml"
  done
}

strip_summary() {
  local d=$1
  python3 - "$d/summary.json" <<'PY'
import json, sys
p = sys.argv[1]
runs = json.load(open(p))
for r in runs:
    r.pop("timing", None)
json.dump(runs, open(p + ".cmp", "w"), indent=1, sort_keys=True)
PY
  find "$d" -type f ! -name trips.csv ! -name trace.csv ! -name summary.json.cmp -delete
}

compare() {
  local a=$1 b=$2 bad=0 n=0
  for d in "$a"/*; do
    local name
    name=$(basename "$d")
    while IFS= read -r f; do
      n=$((n + 1))
      if ! cmp -s "$d/$f" "$b/$name/$f"; then
        echo "DIFFERS: $name/$f"
        bad=1
      fi
    done < <(cd "$d" && find . -type f | sort)
  done
  if [ "$(ls "$a" | wc -l)" != "$(ls "$b" | wc -l)" ]; then
    echo "DIFFERS: the two folders hold different runs"
    bad=1
  fi
  [ $bad = 0 ] && echo "identical: $n files in $(ls "$a" | wc -l) runs"
  return $bad
}

case "${1:-}" in
  record) shift; record "$@" ;;
  compare) shift; compare "$@" ;;
  *) sed -n "2,16p" "$0"; exit 2 ;;
esac

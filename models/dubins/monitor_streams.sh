#!/usr/bin/env bash
# Deployment logs for the change monitor (issue 30, "The Dubins case"): the
# committed regularized model models/dubins/lam10_zu4 encodes 200 episodes
# of each world, generated with `dubins generate --single` (one all.npz,
# every episode in id order, no split):
#
#   unchanged      the paper's world (1 m/s, obstacle 0.4 m, the demonstrator)
#   radius0.55     the obstacle's radius 0.55 m (drawn larger, avoided wider)
#   speed1.3       the car at 1.3 m/s
#   random-policy  the random steering alone, no expert (episodes cut before
#                  a collision rather than redrawn)
#
# Writes target/monitor-data/<case>/{all.npz,meta.json} and the encoded log
# target/monitor-data/<case>.npz (z, u, z_pred, z_next, episode, t, state,
# expert, near; one row per transition, an episode's last step has none).
# Every case uses the same seed, so the streams differ by the change alone
# (and by what it does to the random draws). Prints rows and times.
#
#   models/dubins/monitor_streams.sh
#   SEED=501 EPISODES=400 OUT=target/monitor-data-501 models/dubins/monitor_streams.sh
#
# Needs `cargo build -p oodtool-dubins -p oodtool-cli` (BIN: another folder
# with dubins and oodtool). MODEL picks another bundle.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BIN:-$root/target/debug}
model=${MODEL:-$root/models/dubins/lam10_zu4}
out=${OUT:-$root/target/monitor-data}
seed=${SEED:-500}
episodes=${EPISODES:-200}
mkdir -p "$out"

cases=(unchanged radius0.55 speed1.3 random-policy)
flags() {
  case $1 in
    unchanged) ;;
    radius0.55) echo --obstacle-radius 0.55 ;;
    speed1.3) echo --speed 1.3 ;;
    random-policy) echo --policy random ;;
  esac
}
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.2f", b - a }'; }

printf '%-14s %-40s %8s %12s %8s %8s\n' case file steps transitions gen_s enc_s
for c in "${cases[@]}"; do
  t0=$(now)
  # shellcheck disable=SC2046 # the flags are words
  gen=$("$bin/dubins" generate --out "$out/$c" --seed "$seed" --episodes "$episodes" --single $(flags "$c"))
  gen_s=$(since "$t0")
  t0=$(now)
  enc=$("$bin/oodtool" encode --model "$model" --obs "$out/$c/all.npz" --out "$out/$c.npz")
  enc_s=$(since "$t0")
  steps=$(sed -n 's/.*all\.npz: \([0-9]*\) steps.*/\1/p' <<<"$gen")
  transitions=$(sed -n 's/.* into \([0-9]*\) transitions.*/\1/p' <<<"$enc")
  printf '%-14s %-40s %8s %12s %8s %8s\n' "$c" "${out#"$root"/}/$c.npz" "$steps" "$transitions" "$gen_s" "$enc_s"
  sed 's/^/    /' <<<"$gen"
done

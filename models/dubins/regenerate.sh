#!/usr/bin/env bash
# Regenerate the Dubins world models from scratch: the data, vanilla and
# sensitivity-regularized models for each seed, their evaluation JSON
# (models/dubins/runs/), and the bundles: seeds 0 and 1 are committed
# (models/dubins/vanilla, models/dubins/regularized, models/dubins/<variant>_seed1),
# the other seeds' go to
# target/dubins/bundles/<variant>_seed<S>/; then the lever study of
# models/dubins/levers.sh (seed 0; two of them on the others). Then checks
# the committed bundles with the oodtool CLI, and prints how long it all took.
#
#   models/dubins/regenerate.sh                  # seeds 0 1 and the lever study, the default steps
#   LEVERS=0 models/dubins/regenerate.sh         # without the lever study (models/dubins/levers.sh)
#   SEEDS=0 STEPS=400 models/dubins/regenerate.sh  # a quick smoke run (writes the same places)
#
# Extra arguments go to every train.py call. jax picks its device itself: the
# same script runs on a GPU machine where jax sees one.
set -euo pipefail
cd "$(dirname "$0")/../.."

PY=${PY:-deps/pyenv/bin/python}
OUT=${DUBINS_OUT:-target/dubins}
SEEDS=${SEEDS:-0 1}
STEPS=${STEPS:-12000}
DATA_SEED=${DATA_SEED:-0}
PROBE_SEED=${PROBE_SEED:-1000}
t0=$(date +%s)
elapsed() { echo "$(( $(date +%s) - t0 ))s"; }

mkdir -p "$OUT/logs"
cargo build --release -q -p oodtool-dubins
echo "== data (seed $DATA_SEED) and the probe set for g (seed $PROBE_SEED) [$(elapsed)]"
cargo run --release -q -p oodtool-dubins -- generate --out "$OUT/data" --seed "$DATA_SEED"
# Only its test split is used: rendered successors under perturbed controls, to measure the true response.
cargo run --release -q -p oodtool-dubins -- generate --out "$OUT/probe" --seed "$PROBE_SEED" --episodes 100

for seed in $SEEDS; do
  for variant in vanilla regularized; do
    lam=0
    [ "$variant" = regularized ] && lam=0.4
    # Seeds 0 and 1 are committed (seed 1 as the twins the closed-loop comparisons need).
    case "$seed" in
      0) bundle=models/dubins/$variant ;;
      1) bundle=models/dubins/${variant}_seed1 ;;
      *) bundle=$OUT/bundles/${variant}_seed$seed ;;
    esac
    echo "== $variant seed $seed -> $bundle [$(elapsed)]"
    # The regularized run starts from the vanilla run's warm-up checkpoint (identical up to there).
    "$PY" models/dubins/train.py --data "$OUT/data" --probe "$OUT/probe/test.npz" --seed "$seed" --lam "$lam" \
      --variant "$variant" --steps "$STEPS" --ckpt-dir "$OUT/ckpt" --export "$bundle" "$@" \
      2>&1 | grep --line-buffered -v "^WARNING\|Warning" | tee "$OUT/logs/${variant}_seed$seed.log"
  done
done

# The lever study (models/dubins/levers.sh): every lever on seed 0, and the
# settings it singles out (lambda = 10, support ranked in z and in (z, u);
# the committed recurrent pair) on the other seeds, from their warm-up
# checkpoints.
if [ "${LEVERS:-1}" = 1 ]; then
  for seed in $SEEDS; do
    levers="lam10 lam10_zu4 rssm_long rssm_long_deter_lam30_g0.48"
    [ "$seed" = 0 ] && levers=
    echo "== the lever study, seed $seed: ${levers:-all} [$(elapsed)]"
    # shellcheck disable=SC2086 # $levers is a list (empty: every lever)
    SEED=$seed STEPS=$STEPS PY=$PY DUBINS_OUT=$OUT models/dubins/levers.sh $levers
  done
fi

echo "== CLI checks of the committed bundles [$(elapsed)]"
cargo build -q -p oodtool
for variant in vanilla regularized lam10_zu4 rssm_long rssm_long_deter_lam30_g0.48; do
  b=models/dubins/$variant
  [ -f "$b/bundle.json" ] || continue
  target/debug/oodtool inspect "$b"
  target/debug/oodtool encode --model "$b" --obs "$OUT/data/test.npz" --out "$OUT/enc_$variant.npz"
  # The recurrent twin has no hinge of its own: it is checked at its regularized model's.
  run=$variant
  [ "$variant" = rssm_long ] && run=rssm_long_deter_lam30_g0.48
  g=$("$PY" -c "import json; r = json.load(open('models/dubins/runs/${run}_seed0.json')); print(r['g'] or r['g_reference']['g'])")
  # The check at its defaults: the round-off of the float32 differences (up to 1.7e-2 relative on the
  # recurrent models' smallest tangents at the default step) lies within the noise floor it allows for.
  target/debug/oodtool sensitivity --model "$b" --data "$OUT/enc_$variant.npz" --g "$g" --group near --check-jvp \
    --out "$OUT/sens_$variant.csv"
done
echo "== regenerated in $(elapsed)"

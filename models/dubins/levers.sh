#!/usr/bin/env bash
# The lever study: seed-0 regularized runs that each change one thing from the
# paper's settings (lambda = 0.4, beta = 0.3, support ranked in z, g = 1 x the
# true response), to find what makes the regularizer act. Each run resumes from
# the vanilla run's warm-up checkpoint when its warm-up is the same (the
# fingerprint decides), writes models/dubins/runs/<lever>_seed0.json and a bundle
# at target/dubins/bundles/<lever>_seed0/, where `dubins report` finds it.
#
#   models/dubins/levers.sh                 # every lever, in the order below
#   models/dubins/levers.sh lam100 beta0.1  # just these
#
# Needs the data, probe and checkpoints of models/dubins/regenerate.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."

PY=${PY:-deps/pyenv/bin/python}
OUT=${DUBINS_OUT:-target/dubins}
STEPS=${STEPS:-12000}

lever_args() {
  case "$1" in
    # lambda: the paper's 0.4 barely acts against this loss's scale (the README says why).
    lam10) echo "--lam 10" ;;
    lam100) echo "--lam 100" ;;
    lam1000) echo "--lam 1000" ;;
    # The others at lambda = 100, one change each.
    lam100_beta0.1) echo "--lam 100 --beta 0.1" ;;   # a smaller, denser high-support set
    lam100_zu4) echo "--lam 100 --support zu --u-scale 4" ;;  # support ranked in (z, 4u)
    lam100_g3x) echo "--lam 100 --g-mult 3" ;;        # a larger margin
    lam100_gmedian) echo "--lam 100 --g-rule median" ;;  # lift the less sensitive half only
    # The latent scale: mu layer-normalised, its own vanilla twin first (the
    # regularized run resumes from that run's warm-up checkpoint).
    layernorm) echo "--latent-norm layernorm" ;;
    layernorm_lam100) echo "--latent-norm layernorm --lam 100" ;;
    *) echo "unknown lever '$1'" >&2; return 1 ;;
  esac
}
ALL="lam10 lam100 lam1000 lam100_beta0.1 lam100_zu4 lam100_g3x lam100_gmedian layernorm layernorm_lam100"

t0=$(date +%s)
mkdir -p "$OUT/logs" "$OUT/bundles"
for lever in ${*:-$ALL}; do
  extra=$(lever_args "$lever")
  echo "== $lever: $extra [$(( $(date +%s) - t0 ))s]"
  # shellcheck disable=SC2086 # $extra is a list of arguments
  "$PY" models/dubins/train.py --data "$OUT/data" --probe "$OUT/probe/test.npz" --seed 0 --steps "$STEPS" \
    --ckpt-dir "$OUT/ckpt" --variant "$lever" --export "$OUT/bundles/${lever}_seed0" $extra \
    2>&1 | grep --line-buffered -v "^WARNING\|Warning" | tee "$OUT/logs/${lever}_seed0.log"
done
echo "== levers done in $(( $(date +%s) - t0 ))s"

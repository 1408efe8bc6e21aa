#!/usr/bin/env bash
# The lever study: runs that each change one or two things from the
# paper's settings (lambda = 0.4, beta = 0.3, support ranked in z, g = 1 x the
# true response), to find what makes the regularizer act. Each run resumes from
# the vanilla run's warm-up checkpoint when its warm-up is the same (the
# fingerprint decides), writes models/dubins/runs/<lever>_seed<S>.json and a
# bundle at target/dubins/bundles/<lever>_seed<S>/ (or under models/dubins/,
# see COMMITTED), where `dubins report` finds it. SEED picks the seed (default 0).
#
#   models/dubins/levers.sh                 # every lever, in the order below
#   models/dubins/levers.sh lam10 lam10_zu4  # just these
#   SEED=1 models/dubins/levers.sh lam10     # another seed (its warm-up checkpoint too)
#
# Needs the data, probe and checkpoints of models/dubins/regenerate.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."

PY=${PY:-deps/pyenv/bin/python}
OUT=${DUBINS_OUT:-target/dubins}
STEPS=${STEPS:-12000}  # the Markov levers; RSSM_STEPS for the rssm ones
SEED=${SEED:-0}
RSSM_LONG="--steps 6000 --warmup-frac 0.33333 --anneal-frac 0.26667 --refresh-frac 0.033333 --lr-decay cosine"

lever_args() {
  case "$1" in
    # lambda: the paper's 0.4 barely acts against this loss's scale (the README says why).
    lam10) echo "--lam 10" ;;
    lam100) echo "--lam 100" ;;
    lam1000) echo "--lam 1000" ;;
    # The others at lambda = 10, the weight whose lift is most specific to the
    # high-support set (at 100 and more every sample clears g), one change each.
    lam10_beta0.1) echo "--lam 10 --beta 0.1" ;;   # a smaller, denser high-support set
    lam10_zu4) echo "--lam 10 --support zu --u-scale 4" ;;  # support ranked in (z, 4u)
    lam10_g3x) echo "--lam 10 --g-mult 3" ;;        # a larger margin
    lam10_gmedian) echo "--lam 10 --g-rule median" ;;  # lift the less sensitive half only
    # The latent scale: mu layer-normalised, its own vanilla twin first (the
    # regularized run resumes from that run's warm-up checkpoint).
    layernorm) echo "--latent-norm layernorm" ;;
    layernorm_lam10) echo "--latent-norm layernorm --lam 10" ;;
    # Margins from detectability: `oodtool sensitivity --detector` on the
    # vanilla model puts the g at which a kNN score crosses tau at |du| = 0.5
    # on half the high-support rows near 0.5 (the natural response is 0.005);
    # g around it, at lambda 10 and above, support ranked in (z, 4u).
    det_g0.05) echo "--lam 10 --support zu --u-scale 4 --g 0.05" ;;
    det_g0.15) echo "--lam 10 --support zu --u-scale 4 --g 0.15" ;;
    det_g0.5) echo "--lam 10 --support zu --u-scale 4 --g 0.5" ;;
    det_g1.5) echo "--lam 10 --support zu --u-scale 4 --g 1.5" ;;
    det_lam30_g0.15) echo "--lam 30 --support zu --u-scale 4 --g 0.15" ;;
    det_lam30_g0.5) echo "--lam 30 --support zu --u-scale 4 --g 0.5" ;;
    det_lam100_g0.5) echo "--lam 100 --support zu --u-scale 4 --g 0.5" ;;
    # The latent's scale: a weaker KL to N(0, I) lets the encoder stretch the
    # heading, so that the true successor moves as far as the margin asks;
    # its own vanilla twin first.
    det_kl0.01) echo "--kl 0.01" ;;
    det_kl0.01_g0.5) echo "--kl 0.01 --lam 10 --support zu --u-scale 4 --g 0.5" ;;
    # Training longer: twice the steps, warm-up included, against a vanilla
    # twin trained as long.
    det_long) echo "--steps 24000" ;;
    det_g0.15_long) echo "--lam 10 --support zu --u-scale 4 --g 0.15 --steps 24000" ;;
    det_g0.5_long) echo "--lam 10 --support zu --u-scale 4 --g 0.5 --steps 24000" ;;
    # A recurrent latent (rssm.py, train_rssm.py; 4000 steps of 4 whole
    # episodes): h takes the control directly, as DreamerV3's does, so the
    # successor can carry it without mispredicting the image. Its own vanilla
    # twin first; the margins from `oodtool sensitivity --detector` on it.
    rssm) echo "" ;;
    rssm_g*) echo "--lam 10 --support zu --u-scale 4 --g ${1#rssm_g}" ;;
    # The hinge on h's part of J_u F alone (the whole of it was met by the
    # prior mean, at a cost in E_z).
    rssm_deter_g*) echo "--lam 10 --support zu --u-scale 4 --reg-part deter --g ${1#rssm_deter_g}" ;;
    rssm_deter_lam30_g*) echo "--lam 30 --support zu --u-scale 4 --reg-part deter --g ${1#rssm_deter_lam30_g}" ;;
    rssm_deter_lam100_g*) echo "--lam 100 --support zu --u-scale 4 --reg-part deter --g ${1#rssm_deter_lam100_g}" ;;
    # Training longer: 6000 steps, 4000 of them after the same warm-up (2000
    # steps, the KL ramp over 1600, a refresh every 200: the 4000-step runs'
    # checkpoint), with the learning rate falling along a cosine to 0.1x
    # after it. The twin first, then the hinge on h at lambda 30.
    rssm_long) echo "$RSSM_LONG" ;;
    rssm_long_deter_lam30_g*) echo "$RSSM_LONG --lam 30 --support zu --u-scale 4 --reg-part deter --g ${1#rssm_long_deter_lam30_g}" ;;
    *) echo "unknown lever '$1'" >&2; return 1 ;;
  esac
}
# Seeds 0 and 1 of these are committed, at models/dubins/<lever>/ and
# models/dubins/<lever>_seed1/: the support-specific regularized model the
# safety filter runs on, and the recurrent model a detector can see through
# (selected on the validation split) with its vanilla twin.
COMMITTED="lam10_zu4 rssm_long rssm_long_deter_lam30_g0.48"
ALL="lam10 lam100 lam1000 lam10_beta0.1 lam10_zu4 lam10_g3x lam10_gmedian layernorm layernorm_lam10 rssm_long rssm_long_deter_lam30_g0.48"

t0=$(date +%s)
mkdir -p "$OUT/logs" "$OUT/bundles"
for lever in ${*:-$ALL}; do
  extra=$(lever_args "$lever")
  echo "== $lever: $extra [$(( $(date +%s) - t0 ))s]"
  bundle=$OUT/bundles/${lever}_seed$SEED
  if [[ " $COMMITTED " == *" $lever "* ]]; then
    [ "$SEED" = 0 ] && bundle=models/dubins/$lever
    [ "$SEED" = 1 ] && bundle=models/dubins/${lever}_seed1
  fi
  if [[ $lever == rssm* ]]; then
    run=(models/dubins/train_rssm.py --steps "${RSSM_STEPS:-4000}")
  else
    run=(models/dubins/train.py --probe "$OUT/probe/test.npz" --steps "$STEPS")
  fi
  # shellcheck disable=SC2086 # $extra is a list of arguments
  "$PY" "${run[@]}" --data "$OUT/data" --seed "$SEED" --ckpt-dir "$OUT/ckpt" --variant "$lever" \
    --export "$bundle" $extra 2>&1 | grep --line-buffered -v "^WARNING\|Warning" | tee "$OUT/logs/${lever}_seed$SEED.log"
done
echo "== levers done in $(( $(date +%s) - t0 ))s"

#!/usr/bin/env bash
# The open-loop detection table: for each Dubins model and each built-in
# surrogate (defaults, alpha 0.1), `oodtool perturb` on the near-obstacle
# expert rows of an evaluation split. Writes target/dubins/detection/ and
# prints the Markdown table of models/dubins/README.md.
#
#   models/dubins/detection.sh                       # the committed models, on the test split
#   EVAL_SEED=2000 models/dubins/detection.sh DIR... # model selection: a validation split
#
# The detectors are fitted on the train split and calibrated on the cal split
# of the models' own training data (`dubins generate --seed 0`, 900 episodes).
# The evaluation split is that data's test split (EVAL_SEED=0, the default,
# what the tables report) or the test split of another data seed, kept apart
# from everything the detectors and models saw: select models on that one.
# Arguments are bundle folders (default: the committed seed-0 models); a
# model's runs/<name>.json, when there is one, gives the E_z column.
# Needs `cargo build --workspace` (BIN: another folder with oodtool, dubins
# and the plugins). SURROGATES picks the surrogates.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin=${BIN:-$root/target/debug}
out="$root/target/dubins/detection"
episodes=${EPISODES:-900}
eval_seed=${EVAL_SEED:-0}
surrogates=${SURROGATES:-knn fm ensemble}
models=()
for m in "$@"; do models+=("$(cd "$m" && pwd)"); done
[ ${#models[@]} = 0 ] && models=("$root/models/dubins/vanilla" "$root/models/dubins/regularized" "$root/models/dubins/lam10_zu4")
mkdir -p "$out"
cd "$out"
[ -f data/meta.json ] || "$bin/dubins" generate --out data --seed 0 --episodes "$episodes" >/dev/null
evaldir=data
if [ "$eval_seed" != 0 ]; then
  evaldir=eval_seed$eval_seed
  [ -f "$evaldir/meta.json" ] || "$bin/dubins" generate --out "$evaldir" --seed "$eval_seed" --episodes "$episodes" >/dev/null
fi
tag=$evaldir
names=()
for m in "${models[@]}"; do
  name=$(basename "$m")
  names+=("$name")
  for part in train cal; do
    [ -f "${name}_$part.npz" ] && [ "${name}_$part.npz" -nt "$m/bundle.json" ] ||
      "$bin/oodtool" encode --model "$m" --obs "data/$part.npz" --out "${name}_$part.npz" >/dev/null
  done
  for s in $surrogates; do
    if ! [ -f "${name}_$s/detector.json" ] || ! [ "${name}_$s/detector.json" -nt "${name}_train.npz" ]; then
      "$bin/oodtool" fit --surrogate "$s" --train "${name}_train.npz" --out "${name}_$s" --force >/dev/null
      "$bin/oodtool" calibrate --detector "${name}_$s" --data "${name}_cal.npz" --alpha 0.1 >/dev/null
    fi
    "$bin/oodtool" perturb --model "$m" --detector "${name}_$s" --obs "$evaldir/test.npz" \
      --du 0.1,0.25,0.5,1.0 --group near,expert --out "${name}_${s}_$tag.json" >/dev/null
    echo "$name $s done" >&2
  done
done
"$root/deps/pyenv/bin/python" - "$out" "$tag" "$root/models/dubins/runs" "$surrogates" "${names[@]}" <<'PY'
import json, sys, os
out, tag, runs, surrogates, names = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4].split(), sys.argv[5:]
group = "near=1 expert=1"
print(f"evaluation split: {tag}/test.npz, near-obstacle expert rows")
print("| model | surrogate | " + " | ".join(f"|du| = {d}: det / pred / AUROC" for d in (0.1, 0.25, 0.5, 1.0)) + " | FRR | E_z |")
print("|---|---|" + "---|" * 6)
for name in names:
    ez = "–"
    for cand in (f"{name}.json", f"{name}_seed0.json"):
        if os.path.exists(os.path.join(runs, cand)):
            ez = f"{json.load(open(os.path.join(runs, cand)))['ez']:.5f}"
            break
    for s in surrogates:
        r = json.load(open(os.path.join(out, f"{name}_{s}_{tag}.json")))
        base = next(b for b in r["baselines"] if b["group"] == group)
        cells = [f"{row['detection'][0][1]:.3f} / {row['predicted'][0]['detection']:.3f} / {row['auroc']:.2f}"
                 for row in r["rows"] if row["group"] == group]
        print(f"| {name} | {s} | " + " | ".join(cells) + f" | {base['false_rejection'][0][1]:.3f} (n {base['n']}) | {ez} |")
PY

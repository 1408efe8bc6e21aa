#!/usr/bin/env bash
# The open-loop detection table: for each committed Dubins model and each
# built-in surrogate (defaults, alpha 0.1), `oodtool perturb` on the test
# split's near-obstacle expert rows. Writes target/dubins/detection/ and
# prints the Markdown table of models/dubins/README.md.
#   models/dubins/detection.sh            (after cargo build --workspace)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
bin="$root/target/debug"
out="$root/target/dubins/detection"
episodes=${EPISODES:-900}
mkdir -p "$out"
cd "$out"
"$bin/dubins" generate --out data --seed 0 --episodes "$episodes" >/dev/null
for model in vanilla regularized lam10_zu4; do
  m="$root/models/dubins/$model"
  for part in train cal; do
    "$bin/oodtool" encode --model "$m" --obs "data/$part.npz" --out "${model}_$part.npz" >/dev/null
  done
  for s in knn fm ensemble; do
    "$bin/oodtool" fit --surrogate "$s" --train "${model}_train.npz" --out "${model}_$s" --force >/dev/null
    "$bin/oodtool" calibrate --detector "${model}_$s" --data "${model}_cal.npz" --alpha 0.1 >/dev/null
    "$bin/oodtool" perturb --model "$m" --detector "${model}_$s" --obs data/test.npz \
      --du 0.1,0.25,0.5,1.0 --group near,expert --out "${model}_$s.json" >/dev/null
    echo "$model $s done" >&2
  done
done
python3 - "$out" <<'PY'
import json, sys, os
out = sys.argv[1]
print("| model | surrogate | " + " | ".join(f"|du| = {d}: det / pred / AUROC" for d in (0.1, 0.25, 0.5, 1.0)) + " |")
print("|---|---|" + "---|" * 4)
for model in ("vanilla", "regularized", "lam10_zu4"):
    for s in ("knn", "fm", "ensemble"):
        r = json.load(open(os.path.join(out, f"{model}_{s}.json")))
        base = next(b for b in r["baselines"] if b["group"] == "near=1 expert=1")
        cells = []
        for row in r["rows"]:
            if row["group"] == "near=1 expert=1":
                cells.append(f"{row['detection'][0][1]:.3f} / {row['predicted'][0]['detection']:.3f} / {row['auroc']:.2f}")
        print(f"| {model} | {s} | " + " | ".join(cells) + f" |  <!-- FRR {base['false_rejection'][0][1]:.3f}, n {base['n']} -->")
PY

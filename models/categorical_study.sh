#!/usr/bin/env bash
# Surrogates on a latent with categorical parts: split an observation file
# by episode (70/15/15), encode it, and for each surrogate fit on train,
# calibrate at alpha = 0.1 on cal, and report on test: tau against the
# median calibration score, the false-rejection rate, whether every score
# is finite, and the AUROC of the test transitions with their controls
# moved out of the bundle's bounds (u x 3) against the same transitions.
#
#   models/categorical_study.sh BUNDLE OBS OUT [SURROGATE...]
#   models/categorical_study.sh models/fixtures/rssm_sparse models/fixtures/rssm_sparse/obs.npz target/cat/sparse
#
# Needs `cargo build --workspace` and the models/ Python environment
# (deps/pyenv); OODTOOL picks another binary (its plugins beside it), and
# CATEGORICAL=raw or standardize sets fm and ensemble's `categorical` key.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
oodtool=${OODTOOL:-$root/target/debug/oodtool}
py=${PY:-$root/deps/pyenv/bin/python}
[ $# -ge 3 ] || { sed -n 2,13p "$0"; exit 2; }
bundle=$1 obs=$2 out=$3
shift 3
surrogates=${*:-knn fm ensemble}
mkdir -p "$out"
"$oodtool" split --data "$obs" --out-prefix "$out/obs" >/dev/null
"$py" - "$out/obs_test.npz" "$out/obs_test_oob.npz" <<'PY'
import sys
import numpy as np
d = dict(np.load(sys.argv[1]))
d["u"] = (d["u"] * 3.0).astype(d["u"].dtype)
np.savez(sys.argv[2], **d)
PY
for part in train cal test test_oob; do
  "$oodtool" encode --model "$bundle" --obs "$out/obs_$part.npz" --out "$out/$part.npz" >/dev/null 2>"$out/encode.err" || { cat "$out/encode.err" >&2; exit 1; }
done
for s in $surrogates; do
  rm -f "$out/${s}_eval.json"
  cfg=(); [ "$s" = knn ] || [ -z "${CATEGORICAL:-}" ] || cfg=(--config "categorical=$CATEGORICAL")
  "$oodtool" fit --surrogate "$s" --train "$out/train.npz" --out "$out/$s" --force "${cfg[@]}" >/dev/null
  "$oodtool" calibrate --detector "$out/$s" --data "$out/cal.npz" --alpha 0.1 2>"$out/${s}_calibrate.err" >/dev/null || continue
  for part in cal test test_oob; do
    "$oodtool" score --detector "$out/$s" --data "$out/$part.npz" --out "$out/${s}_$part.npy" >/dev/null || true
  done
  "$oodtool" eval --detector "$out/$s" --id "$out/test.npz" --ood "$out/test_oob.npz" --json >"$out/${s}_eval.json"
done
"$py" - "$out" $surrogates <<'PY'
import json, sys, os
import numpy as np
out, surrogates = sys.argv[1], sys.argv[2:]
z = np.load(os.path.join(out, "train.npz"))["z"]
print(f"{os.path.basename(out)}: Dz = {z.shape[1]}, {len(z)} training transitions, "
      f"{int((z.std(axis=0) == 0).sum())} dimensions constant in training")
print("| surrogate | tau | median cal score | tau / median | FRR test (alpha 0.1) | all scores finite | max test score | AUROC u x 3 |")
print("|---|---|---|---|---|---|---|---|")
for s in surrogates:
    if not os.path.exists(os.path.join(out, f"{s}_eval.json")):
        print(f"| {s} | calibrate refused: {open(os.path.join(out, f'{s}_calibrate.err')).read().strip()} |")
        continue
    ev = json.load(open(os.path.join(out, f"{s}_eval.json")))
    tau = ev["alphas"][0]["tau"]
    # columns: index, score, p-value, OOD flag
    scores = {p: np.load(os.path.join(out, f"{s}_{p}.npy"))[:, 1] for p in ("cal", "test", "test_oob")}
    finite = all(np.isfinite(v).all() for v in scores.values())
    med = float(np.median(scores["cal"]))
    frr = ev["alphas"][0]["id_rejection"]
    print(f"| {s} | {tau:.4g} | {med:.4g} | {tau / med if med else float('nan'):.3g} | {frr:.3f} | {finite} | "
          f"{np.nanmax(scores['test']):.4g} | {ev['auroc']:.3f} |")
PY

#!/bin/sh
# The Python wheel and the C library installed outside the source tree, then
# run with the tree's target/ and deps/ hidden: each must find its plugins
# and ONNX Runtime in its own install, not where it was built.
#
# usage: relocated.sh WHEEL_DIR PLUGIN_PROFILE   (run by `make relocated`)
set -eu
root=$(cd "$(dirname "$0")/../../.." && pwd)
wheels=$(cd "$1" && pwd)
profile=$2
work=$(mktemp -d "${TMPDIR:-/tmp}/oodtool-relocated.XXXXXX")
trap 'rm -rf "$work"' EXIT
unset OODTOOL_PLUGIN_PATH ORT_DYLIB_PATH

cp -r "$root/models/fixtures/mlp" "$work/bundle"
cp -r "$root/tests/fixtures/detectors/mlp-knn" "$work/detector"

echo "== the wheel, installed in a fresh venv in $work"
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install --quiet "$wheels"/oodtool-*.whl
cat > "$work/step.py" <<'PY'
import sys
import numpy as np
import oodtool

assert oodtool.__file__.startswith(sys.argv[1]), oodtool.__file__
f = oodtool.Filter.open("bundle", "detector")
obs = np.load("bundle/obs.npz")["obs"]
z = f.observer().observe(obs[0], np.zeros(f.du))
d = f.filter(z, np.zeros(f.du, np.float32), oodtool.Uniform(16, seed=0), 0.1)
print(f"python: one filter step, plugin {f.plugin}, tau {d.tau:.4g}, from {oodtool.__file__}")
PY

echo "== the C library, installed under $work/prefix"
make -C "$root" --no-print-directory install-capi PREFIX="$work/prefix" PROFILE="$profile" >/dev/null
flags=$(PKG_CONFIG_PATH="$work/prefix/lib/pkgconfig" pkg-config --cflags --libs oodtool)
# shellcheck disable=SC2086
cc -std=c11 -o "$work/filter_c" "$root/examples/c/filter.c" $flags -Wl,-rpath,"$work/prefix/lib"
zeros() { python3 -c "print(','.join(['0'] * $1))"; }
c_args="bundle detector '' $(zeros 8) $(zeros 2) $(zeros 6)"

run_hidden() {
    script="cd '$work' && '$work/venv/bin/python' step.py '$work/venv' && ./filter_c $c_args > c.out && head -3 c.out"
    if unshare -m true 2>/dev/null; then
        echo "== both, with $root/target and $root/deps hidden (a private mount namespace)"
        unshare -m sh -c "mount -t tmpfs none '$root/target' && mount -t tmpfs none '$root/deps' && $script"
    else
        echo "== both, with $root/target and $root/deps moved away"
        mv "$root/target" "$root/target.hidden" && mv "$root/deps" "$root/deps.hidden"
        trap 'mv "$root/target.hidden" "$root/target"; mv "$root/deps.hidden" "$root/deps"; rm -rf "$work"' EXIT
        sh -c "$script"
    fi
}
run_hidden
echo "relocated installs: ok"

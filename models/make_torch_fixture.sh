#!/usr/bin/env bash
# Makes the PyTorch fixture models/fixtures/torch_mlp and its reference once,
# in deps/torchenv (pinned by models/requirements-torch.txt; about 5.5 GB with
# torch's CUDA packages, 2 minutes to install on a fast link), and runs the
# PyTorch export helper's tests there. The output is committed; the Rust
# tests read it without torch. Rerunning reproduces the files byte for byte.
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=deps/torchenv
if [ ! -x "$ENV/bin/python" ] || ! cmp -s models/requirements-torch.txt "$ENV/requirements-torch.txt"; then
  rm -rf "$ENV"
  python3 -m venv "$ENV"
  "$ENV/bin/pip" install --quiet -r models/requirements-torch.txt
  cp models/requirements-torch.txt "$ENV/requirements-torch.txt"
fi
"$ENV/bin/python" models/make_torch_fixture.py
"$ENV/bin/python" -m pytest -q -p no:logging models/tests/test_export_torch.py

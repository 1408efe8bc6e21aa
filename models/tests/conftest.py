"""Puts models/ on sys.path so the tests import the modules as a user would."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# XLA's CPU backend spends seconds optimizing the threefry PRNG kernels that
# every Hutchinson probe draw compiles; the tests' arrays are tiny, so skip
# the LLVM optimizations (same semantics, far quicker compiles on a loaded
# machine). Must be set before jax initializes its backend.
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

"""oodtool: the safety filter of a learned world model, from Python.

Open a world-model bundle and a calibrated detector, then ask, every control
step, whether a control is safe from here and, if not, which one is::

    import numpy as np, oodtool
    f = oodtool.Filter.open("bundle/", "detector/")
    d = f.filter(z, u_ref, oodtool.Uniform(k=16, seed=step), alpha=0.1)
    u = fallback() if d.needs_fallback else d.control

Arrays are converted to C-contiguous float32 (observations the bundle
declares uint8 must be uint8); the GIL is released while a call runs.
ONNX Runtime is the library of the ``onnxruntime`` package; the built-in
plugins (knn, fm, ensemble) ship in the package's ``plugins/`` folder.
"""

import glob as _glob
import os as _os

import onnxruntime as _onnxruntime


def _onnxruntime_library():
    capi = _os.path.join(_os.path.dirname(_onnxruntime.__file__), "capi")
    found = sorted(_glob.glob(_os.path.join(capi, "libonnxruntime.so*")))
    if not found:
        raise ImportError(f"the onnxruntime package has no libonnxruntime in {capi}")
    return found[0]


from ._oodtool import (  # noqa: E402
    AlphaNotCalibrated,
    Decision,
    Discrete,
    MAX_CANDIDATES,
    Filter,
    Grid,
    InputFileError,
    Monitor,
    Observer,
    OodError,
    PluginFailure,
    PluginNotFound,
    RuntimeUnavailable,
    Uniform,
    UsageError,
    __version__,
    use_onnxruntime,
    use_package_plugins,
)

use_onnxruntime(_onnxruntime_library())
# The built-in plugins ship inside the package; a call that names no
# plugin_dirs searches them first, then OODTOOL_PLUGIN_PATH and the user's.
_plugins = _os.path.join(_os.path.dirname(__file__), "plugins")
use_package_plugins([_plugins] if _os.path.isdir(_plugins) else [])

__all__ = [
    "AlphaNotCalibrated",
    "Decision",
    "Discrete",
    "MAX_CANDIDATES",
    "Filter",
    "Grid",
    "InputFileError",
    "Monitor",
    "Observer",
    "OodError",
    "PluginFailure",
    "PluginNotFound",
    "RuntimeUnavailable",
    "Uniform",
    "UsageError",
    "__version__",
]

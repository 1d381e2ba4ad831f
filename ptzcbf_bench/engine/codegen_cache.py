"""The kernel cache: generated modules written once under a cache folder and imported from there.

numba's ``cache=True`` keeps a compiled function on disk beside its module's file, and only for
functions whose callees are module-level functions; so every generated kernel (and every
compiled loop over a pair of kernels) is a real module file here, named by a hash of its source.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
from pathlib import Path
from types import ModuleType

from ptzcbf_bench.engine.codegen import TraceError
from ptzcbf_bench.model.paths import kernel_dir

__all__ = ["HELPERS", "compiled_copy", "import_source", "kernel_dir"]


_MODULES: dict[str, ModuleType] = {}


def import_source(source: str, prefix: str = "k") -> ModuleType:
    """The module of ``source``: written once (atomically) under :func:`kernel_dir`, imported once.

    Named by a hash of the source, so the same source (whatever its constants' values) is the
    same module and numba's on-disk cache of it is reused; a file whose text differs is rewritten.
    numba checks a cached function against its own file only, not against the functions it calls
    (inlined or not), so the source gets a last comment line with a digest of every module it
    imports from (:func:`_callee_stamp`): an edit or an upgrade of the gi kernel, the check or a
    user's disturbance module makes a new module rather than reusing stale machine code.
    """
    source = source + _callee_stamp(source)
    digest = hashlib.sha256(source.encode()).hexdigest()[:20]
    name = f"ptzcbf_gen_{prefix}_{digest}"
    if name in _MODULES:
        return _MODULES[name]
    path = kernel_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != source:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - a .py path always has a loader
        raise TraceError(f"cannot import {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    _MODULES[name] = mod
    return mod


def compiled_copy(module: ModuleType) -> ModuleType:
    """``module``'s numba functions compiled from a copy of its file in the kernel cache.

    numba keeps a cached function as long as its own file is unchanged, with the machine code of every
    callee it inlined or linked from other files: an edit or an upgrade of a callee (the gi kernel, the
    check), or another ``numba.config.LOOP_VECTORIZE``, would leave the old code running. The copy is
    :func:`import_source`'s, named by its text, the files it imports from and that setting, so any of
    them changing makes a new module. The package module stays the code that ruff, mypy and the
    tests read; a test that patches it patches ``compiled_copy(module)``.
    """
    import numba

    head = f"# compiled copy of {module.__name__} (LOOP_VECTORIZE={int(numba.config.LOOP_VECTORIZE)})\n"  # type: ignore[attr-defined]
    return import_source(head + Path(str(module.__file__)).read_text(), "copy")


_IMPORT = re.compile(r"^from ([\w.]+) import", re.MULTILINE)
_STAMPS: dict[str, str] = {}


def _callee_stamp(source: str) -> str:
    """``"# callees: <digest>"`` of the files of the modules ``source`` imports from (``from M import``)."""
    h = hashlib.sha256()
    for name in sorted(set(_IMPORT.findall(source))):
        if name not in _STAMPS:
            spec = importlib.util.find_spec(name)
            origin = getattr(spec, "origin", None) if spec is not None else None
            try:
                _STAMPS[name] = hashlib.sha256(Path(origin).read_bytes()).hexdigest() if origin else name
            except OSError:
                _STAMPS[name] = name
        h.update(f"{name}:{_STAMPS[name]};".encode())
    return f"\n# callees: {h.hexdigest()[:20]}\n"


HELPERS = "\nfrom ptzcbf_bench.engine.kernel_helpers import _max, _min, _sign\n"
"""What a generated module imports for ``np.sign``, ``np.maximum``, ``np.minimum`` on floats
(:mod:`~ptzcbf_bench.engine.kernel_helpers`, ordinary numba functions)."""

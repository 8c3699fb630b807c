"""Loads triton's native library with its own LLVM, so headless MuJoCo rendering and torch training share a process.

With ``MUJOCO_GL=egl`` (or ``osmesa``), ``import mujoco`` loads Mesa, which loads the system's ``libLLVM`` into the
global symbol scope. triton's ``libtriton.so`` carries a private copy of LLVM; loaded after Mesa's, its LLVM references
bind to the system library instead of its own, and the process segfaults in libtriton's static initializers (exit 139,
no Python message). torch imports triton lazily at the first ``optimizer.step()`` (through ``torch._dynamo``), so any
training after ``import gymnasium`` crashed, whatever the user's script did.

The fix is at the loader: :func:`install` adds an import hook that loads ``triton._C.libtriton`` with
``RTLD_DEEPBIND``, so the library resolves its symbols in itself and its own dependencies first. Nothing is imported
eagerly, the import order no longer matters, and triton behaves as before (CUDA kernels included). ``sb3_rmbil``
installs the hook when imported, which ``import gymnasium`` does through the ``gymnasium.envs`` entry point.

The hook cannot help if triton was already loaded after Mesa: that process has crashed by then.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import os
import sys
from types import ModuleType

#: The extension module that links triton's private LLVM.
TARGET = "triton._C.libtriton"


class _DeepBindLoader(importlib.abc.Loader):
    """Wraps the extension loader of :data:`TARGET` and loads it with ``RTLD_DEEPBIND`` added to the dlopen flags."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self._loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        flags = sys.getdlopenflags()
        sys.setdlopenflags(flags | os.RTLD_DEEPBIND)
        try:
            return self._loader.create_module(spec)
        finally:
            sys.setdlopenflags(flags)

    def exec_module(self, module: ModuleType) -> None:
        self._loader.exec_module(module)


class _DeepBindFinder(importlib.abc.MetaPathFinder):
    """Finds :data:`TARGET` with the other finders and hands out a :class:`_DeepBindLoader` for it."""

    def find_spec(self, fullname: str, path=None, target=None) -> importlib.machinery.ModuleSpec | None:  # noqa: ANN001
        if fullname != TARGET:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                if spec.loader is not None:
                    spec.loader = _DeepBindLoader(spec.loader)
                return spec
        return None


def install() -> bool:
    """Installs the hook once (a no-op where ``RTLD_DEEPBIND`` does not exist, e.g. macOS, or triton is loaded).

    Returns:
        Whether the hook is in place for a future import of triton.
    """
    if not hasattr(os, "RTLD_DEEPBIND") or TARGET in sys.modules:
        return False
    if not any(isinstance(f, _DeepBindFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _DeepBindFinder())
    return True

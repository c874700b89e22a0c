"""Lazy re-exports for a package's ``__init__`` (PEP 562).

``from odin_id.planning import solve_plan`` should work, but importing the package must not import every
module of it: ``odin_id.planning.plan`` is read by commands that never solve (and so never load CasADi),
and ``odin track`` imports a few modules of ``odin_id.video`` and ``odin_id.stages`` without pandas or
matplotlib. A package lists its public names with the module that defines each; a name is imported on
first use and then bound in the package.
"""

import importlib
import sys

__all__ = ["lazy_exports"]


def lazy_exports(package, names):
    """Module ``__getattr__``, ``__dir__`` and ``__all__`` for `package`.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : dict[str, str]
        Public name -> the submodule (relative to `package`) that defines it.
    """

    def __getattr__(name):
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{names[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(names))

    return __getattr__, __dir__, sorted(names)

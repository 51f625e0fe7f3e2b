"""Where `cosim.radio`, `cosim.vehicles` and `cosim.scenarios` live, and their old names.

The three folders sit at the repository's top level (the layout README.md describes)
but are imported as subpackages of `cosim`, so an installed `cosim` claims no generic
top-level name. A wheel copies them into `cosim/` (pyproject's `package-dir`); a
source tree (a clone, an editable install, a copy of the tree) has them beside `cosim/`,
and `SourceTreeFinder` finds them there. The old top-level names (`import radio`) still
work from a source tree for a while: they are the same module objects, with a
`DeprecationWarning`.
"""

from __future__ import annotations

import importlib
import importlib.machinery as machinery
import os
import sys
import warnings

SUBPACKAGES = ("radio", "vehicles", "scenarios")
_HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # cosim/
_ROOT = os.path.dirname(_HERE)


def _folder(name: str) -> str | None:
    """The source folder of subpackage `name` when it is not inside `cosim/` itself."""
    if os.path.isfile(os.path.join(_HERE, name, "__init__.py")):
        return None  # an installed wheel: found the ordinary way
    folder = os.path.join(_ROOT, name)
    return folder if os.path.isfile(os.path.join(folder, "__init__.py")) else None


class SourceTreeFinder:
    """Finds `cosim.radio` & co. in the folders beside `cosim/` (their submodules then
    follow from the package's `__path__`), and aliases the old top-level names. (Duck-typed
    as `importlib.abc.MetaPathFinder`: importing that module costs 15 ms.)"""

    def find_spec(self, fullname, path=None, target=None):
        head, _, rest = fullname.partition(".")
        if head in SUBPACKAGES:
            return _alias_spec(fullname)
        if head != "cosim" or rest not in SUBPACKAGES:
            return None
        folder = _folder(rest)
        if folder is None:
            return None
        init = os.path.join(folder, "__init__.py")
        spec = machinery.ModuleSpec(fullname, machinery.SourceFileLoader(fullname, init),
                                    origin=init, is_package=True)  # fmt: skip
        spec.submodule_search_locations = [folder]
        spec.has_location = True
        return spec


class _AliasLoader:
    """Loads an old name as the module its new name already is."""

    def __init__(self, target: str) -> None:
        self.target = target
        self.spec = None

    def create_module(self, spec):
        module = importlib.import_module(self.target)
        self.spec = module.__spec__
        return module

    def exec_module(self, module) -> None:
        module.__spec__ = self.spec  # executed once, under its new name: keep its spec


def _alias_spec(fullname: str):
    target = f"cosim.{fullname}"
    if "." not in fullname:
        warnings.warn(
            f"'import {fullname}' is deprecated: import {target}", DeprecationWarning, stacklevel=3
        )
    return machinery.ModuleSpec(fullname, _AliasLoader(target))


def install() -> None:
    """Put the finder first on `sys.meta_path` (once)."""
    if not any(isinstance(f, SourceTreeFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, SourceTreeFinder())


def alias_self(old: str) -> None:
    """Called by a subpackage imported under its old top-level name (a source tree on
    sys.path): from now on that name is the `cosim.` module, and so are its submodules."""
    install()
    warnings.warn(f"'import {old}' is deprecated: import cosim.{old}", DeprecationWarning,
                  stacklevel=3)  # fmt: skip
    sys.modules[old] = importlib.import_module(f"cosim.{old}")

"""Plug-in modules: a user's Python modules that register controllers before a file is read.

A sweep, tuning or robustness file names them in ``[sweep] plugins = ["my_controller"]``;
the CLI adds ``--plugin MODULE`` (repeatable). A name is a module name (``my_controller``,
``mylab.controllers``) or a path to a ``.py`` file. Module names are looked up first in
the folder of the file that names them, then on ``sys.path`` (so a module next to its
sweep file needs no ``PYTHONPATH``); paths are relative to that folder. Importing the
module runs its :func:`smojax.register_controller` calls.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys

from smojax.studies.files import ConfigError, rule_error

_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def check_names(file: str, key: str, names) -> tuple[str, ...]:
    """Validate a plug-in list's form (strings: module names or ``.py`` paths)."""
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, (list, tuple)):
        raise rule_error(file, key, names, "a list of module names or .py files, e.g. [\"my_controller\"]")
    for n in names:
        if not isinstance(n, str) or not (n.endswith(".py") or _MODULE.fullmatch(n)):
            raise rule_error(file, key, n, "a module name (letters, digits, '_', dots) or a path ending in .py")
    return tuple(names)


def _import_file(path: str):
    name = os.path.splitext(os.path.basename(path))[0]
    mod = sys.modules.get(name)
    if mod is not None and os.path.abspath(getattr(mod, "__file__", "") or "") == os.path.abspath(path):
        return mod
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    return mod


def load_plugins(file: str, key: str, names, base_dir: str | None = None) -> tuple[str, ...]:
    """Import the plug-in modules ``names`` (each once per process).

    Args:
      file, key: where the list came from (for messages), e.g. ``("x.toml", "sweep.plugins")``.
      names: module names or ``.py`` paths.
      base_dir: folder searched first (the file's folder); ``None`` for the working directory.

    Returns:
      The absolute paths of the imported modules' files (recorded with the results).

    Raises:
      ConfigError: naming the file, key and module, with the import error.
    """
    names = check_names(file, key, names)
    base = os.path.abspath(base_dir or os.getcwd())
    files = []
    for n in names:
        try:
            if n.endswith(".py"):
                path = n if os.path.isabs(n) else os.path.join(base, n)
                if not os.path.isfile(path):
                    raise rule_error(file, key, n, f"no such file: {path}")
                mod = _import_file(path)
            else:
                added = base not in sys.path
                if added:
                    sys.path.insert(0, base)
                try:
                    mod = importlib.import_module(n)
                finally:
                    if added:
                        sys.path.remove(base)
        except ConfigError:
            raise
        except ModuleNotFoundError as e:
            raise rule_error(file, key, n, f"cannot import it ({e}); put it next to the file, give its .py path, "
                             "or add its folder to PYTHONPATH") from None
        except Exception as e:  # the plug-in's own error: show it, with its type
            raise rule_error(file, key, n, f"importing it failed: {type(e).__name__}: {e}") from None
        files.append(os.path.abspath(getattr(mod, "__file__", "") or n))
    return tuple(files)

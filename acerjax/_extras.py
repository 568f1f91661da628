"""The optional ``mjx`` extra: MuJoCo, MJX and Brax for the half-cheetah and the peers.

The core install (``pip install acerjax``) leaves them out. The modules that
need them are guarded on import (``acerjax/__init__.py`` calls
:func:`install_import_guard`): a missing extra fails with the command that
installs it, not with a bare ``ModuleNotFoundError`` from deep inside an
import chain.
"""

from __future__ import annotations

import importlib.abc
import importlib.metadata
import sys

# Distributions of the extra (names as pip knows them).
MJX_DISTRIBUTIONS = ("mujoco", "mujoco-mjx", "brax")
INSTALL_HINT = "pip install 'acerjax[mjx]'"

# Modules whose import needs the extra → what the user asked for.
_GUARDED_MODULES = {
    "acerjax.envs.cheetah": "the MJX half-cheetah (acerjax.envs.cheetah)",
    "acerjax.envs.cheetah_c": "the half-cheetah's C engine (acerjax.envs.cheetah_c)",
    "acerjax.envs.cheetah_model": "the half-cheetah model (acerjax.envs.cheetah_model)",
    "acerjax.peers": "the Brax peers (acerjax.peers)",
}


def missing_mjx_distributions() -> list[str]:
    """Distributions of the ``mjx`` extra that are not installed."""
    missing = []
    for name in MJX_DISTRIBUTIONS:
        try:
            importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            missing.append(name)
    return missing


def require_mjx(what: str) -> None:
    """Raises ``ImportError`` naming the extra if any of its packages is missing.

    Args:
      what: what needs the extra, for the message (e.g. "the Brax peers").
    """
    missing = missing_mjx_distributions()
    if missing:
        raise ImportError(
            f"{what}: the optional packages {', '.join(missing)} are not "
            f"installed; install the extra with `{INSTALL_HINT}`"
        )


class _ExtraGuard(importlib.abc.MetaPathFinder):
    """Checks the extra before a guarded module is imported; finds nothing itself."""

    def find_spec(self, fullname, path, target=None):  # noqa: ARG002
        if fullname in _GUARDED_MODULES:
            require_mjx(_GUARDED_MODULES[fullname])
        return None  # the normal finders do the import


def install_import_guard() -> None:
    """Puts the guard first on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _ExtraGuard) for f in sys.meta_path):
        sys.meta_path.insert(0, _ExtraGuard())

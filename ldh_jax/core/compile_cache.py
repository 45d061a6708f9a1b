"""JAX's persistent compilation cache, on by default for every command-line entry point.

A planner kernel takes seconds to minutes to compile on a small CPU, and the same shapes
come back run after run (the same capacity, variant, batch buckets and search modes). With
the cache on, XLA compiles each shape once per machine; later processes load the
executable from disk.

Where the cache lives, in order of precedence:

1. ``--compile-cache DIR|off`` on the commands that plan (``ldh_jax.plan``,
   ``experiments.evaluate``);
2. the environment variable ``LDH_JAX_COMPILE_CACHE`` (a folder, or ``off``);
3. ``$XDG_CACHE_HOME/ldh_jax/xla/<tag>`` (default ``~/.cache/ldh_jax/xla/<tag>``).

``<tag>`` names the jax/jaxlib version and the host CPU's features, so a home folder shared
by machines of different kinds never hands one machine another's executable. A folder named
explicitly is used as it is. A cached executable is the one XLA would compile, so plans
are the same with and without the cache.

The cache is trusted code: do not point it at a folder others may write to.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from typing import Optional

ENV = "LDH_JAX_COMPILE_CACHE"
OFF = "off"
# Compilations shorter than this are not written (tiny helper jits: reading them back costs
# about as much as compiling them).
MIN_COMPILE_SECONDS = 0.1

_UNSET = object()
_active = _UNSET  # the folder configured last (None: off); _UNSET until configure runs, so 'off' always applies


def _cpu_features() -> str:
    """The host CPU's feature flags (Linux ``/proc/cpuinfo``), or its machine name elsewhere."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_tag() -> str:
    """``jax<version>-<machine>-<hash of the CPU features>``: one default folder per kind of machine."""
    import jax
    import jaxlib

    digest = hashlib.sha256(_cpu_features().encode()).hexdigest()[:12]
    return f"jax{jax.__version__}-jaxlib{jaxlib.__version__}-{platform.machine()}-{digest}"


def default_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "ldh_jax", "xla", machine_tag())


def resolve(setting: Optional[str] = None) -> Optional[str]:
    """The cache folder for ``setting`` (a folder, ``off``, or None: the environment, then the default)."""
    if setting is None:
        setting = os.environ.get(ENV) or None
    if setting is None:
        return default_dir()
    if setting.strip().lower() == OFF:
        return None
    return os.path.abspath(os.path.expanduser(setting))


def configure(setting: Optional[str] = None) -> Optional[str]:
    """Point JAX's persistent cache at ``resolve(setting)``, or turn it off; returns the folder.

    Call before the first compilation of the process (shapes compiled before are not
    affected). A folder that cannot be written costs a warning from JAX, not the command.
    """
    global _active
    folder = resolve(setting)  # JAX creates it at the first write
    if folder == _active:
        return folder
    if "jax" not in sys.modules:  # a command that never imports jax pays nothing for the cache
        if folder is None:
            os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
        else:
            os.environ.update(JAX_COMPILATION_CACHE_DIR=folder,
                              JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=str(MIN_COMPILE_SECONDS),
                              JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    else:
        import jax
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()  # a folder set earlier in this process no longer applies
        jax.config.update("jax_compilation_cache_dir", folder)
        if folder is not None:
            jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    _active = folder
    return folder


def entries(folder: str) -> list[str]:
    """The cached executables in ``folder`` (file names), sorted."""
    try:
        return sorted(name for name in os.listdir(folder) if name.endswith("-cache"))
    except FileNotFoundError:
        return []


def add_argument(parser) -> None:
    """``--compile-cache DIR|off`` on a command's argument parser (pass its value to :func:`configure`)."""
    parser.add_argument("--compile-cache", default=None, metavar="DIR|off",
                        help=f"folder of JAX's persistent compilation cache, or 'off' (default: ${ENV}, "
                             "else ~/.cache/ldh_jax/xla/<machine>)")

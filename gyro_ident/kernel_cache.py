"""Whether numba's on-disk cache holds a command's compiled kernels (pure; no Zenoh).

The numerical kernels are ``numba.njit(cache=True)`` functions: the first run on a
machine compiles them (tens of seconds on two cores) and writes them to numba's cache
(``__pycache__`` beside the sources, or ``NUMBA_CACHE_DIR``); later runs load them in
about a second. A command that is about to compile says so first
(:func:`compile_notice`), so that a first run's silence is not mistaken for a hang.

The check reads the cache index file of each dispatcher it is given: the kernels that the
command's warm-up always compiles (:func:`gyro_ident.estimator.warmup.warm_up_kernels`,
:func:`gyro_ident.sim.simulation.warm_up_kernels`). An index holds every compiled signature of
its function, so a kernel met first with new argument types can still compile later.

numba checks a cached kernel against its own source file only: a kernel that calls an
``njit`` function of another module, or reads another module's constant, keeps running
the old code after an edit of that module alone (numba's documentation, "Cache
invalidation"). So the package keeps its kernels in a directory named for a digest of the
numerical core's sources (:func:`core_sources_digest`): ``gyro-ident-<digest>`` inside
``NUMBA_CACHE_DIR`` when it is set, else inside the package's ``__pycache__`` (or the
user's cache directory when that is not writable, or a private temporary one when
neither is). :func:`use_source_keyed_cache` sets it,
once, when the package is imported, before any kernel is declared; an edit anywhere in the
core then compiles every kernel afresh, in a new directory, and an edit of a shell (the
commands, the nodes, the offline tools) compiles nothing.
"""

from __future__ import annotations

import hashlib
import os
import stat
import sys
import tempfile
from collections.abc import Iterable, MutableMapping
from pathlib import Path

__all__ = ["CORE_PACKAGES", "KEEP_OTHER_DIRS", "compile_notice", "core_sources_digest",
           "kernel_cache_dir", "remove_stale_kernel_dirs", "stale_kernel_dirs",
           "uncached_kernels", "use_source_keyed_cache"]

#: The subpackages whose sources a kernel can reach (the layers below the shells and the
#: offline tools; the package's own top-level modules are included as well).
CORE_PACKAGES = ("estimator", "sim", "model", "protocol")
#: The prefix of a source-keyed kernel directory's name.
_TAG = "gyro-ident-"
#: Source-keyed kernel directories of other sources kept beside the current one: the
#: most recently modified this many (another checkout or version sharing the base).
KEEP_OTHER_DIRS = 2


def core_sources_digest(package_dir: str | os.PathLike[str]) -> str:
    """A digest of the numerical core's sources: 16 hex digits.

    Parameters
    ----------
    package_dir
        The ``gyro_ident`` package directory.

    Returns
    -------
    str
        SHA-256 over the relative path and the bytes of every ``*.py`` file at the
        package's top level and under :data:`CORE_PACKAGES`, in sorted order.
    """
    root = Path(package_dir)
    files = sorted([*root.glob("*.py"),
                    *(p for sub in CORE_PACKAGES for p in (root / sub).rglob("*.py"))])
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def _writable(path: Path) -> bool:
    """Whether ``path`` or its nearest existing parent is a writable directory."""
    for parent in (path, *path.parents):
        if parent.exists():
            return parent.is_dir() and os.access(parent, os.W_OK | os.X_OK)
    return False


def kernel_cache_dir(package_dir: str | os.PathLike[str], environ: dict[str, str]) -> str:
    """The directory numba caches this package's kernels in.

    Parameters
    ----------
    package_dir
        The ``gyro_ident`` package directory.
    environ
        The environment: ``NUMBA_CACHE_DIR``, ``XDG_CACHE_HOME``, ``HOME`` are read.

    Returns
    -------
    str
        The absolute path ``<base>/gyro-ident-<digest>`` (:func:`core_sources_digest`).
        ``<base>`` is ``NUMBA_CACHE_DIR`` if set (its parent, if it already names a
        source-keyed directory, so that a child process keeps its parent's choice), else
        the package's ``__pycache__`` if writable, else ``$XDG_CACHE_HOME/gyro-ident``
        (``~/.cache/gyro-ident``) if writable, else :func:`_private_temp_base` (a
        read-only install run without a home: numba refuses a cached kernel with nowhere
        to write it).
    """
    tag = _TAG + core_sources_digest(package_dir)
    given = environ.get("NUMBA_CACHE_DIR", "")
    if given:
        base = Path(given).absolute()
        if base.name.startswith(_TAG):
            base = base.parent
    else:
        base = Path(package_dir).absolute() / "__pycache__"
        if not _writable(base):
            home = environ.get("XDG_CACHE_HOME") or os.path.join(
                environ.get("HOME") or os.path.expanduser("~"), ".cache")
            base = Path(home).absolute() / "gyro-ident"
            if not _writable(base):
                base = _private_temp_base()
    return str(base / tag)


def _private_temp_base() -> Path:
    """``$TMPDIR/gyro-ident-<uid>``, created mode 0700, when it is this user's alone;
    else a new private temporary directory (numba's cache holds code it loads: never a
    directory another user could have written)."""
    base = Path(tempfile.gettempdir()) / f"gyro-ident-{os.getuid()}"
    try:
        base.mkdir(mode=0o700, exist_ok=True)
        st = base.lstat()
        if stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077:
            return base
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="gyro-ident-"))


def use_source_keyed_cache(package_dir: str | os.PathLike[str],
                           environ: MutableMapping[str, str] | None = None) -> str:
    """Point numba's cache at :func:`kernel_cache_dir` (``NUMBA_CACHE_DIR`` of this
    process and its children, and ``numba.config.CACHE_DIR`` if numba is imported).

    Parameters
    ----------
    package_dir
        The ``gyro_ident`` package directory.
    environ
        The environment to read and set (default ``os.environ``).

    Returns
    -------
    str
        The directory. Where numba cannot create it, numba falls back to its own
        locations (``__pycache__`` beside each source, then its user-wide cache).
    """
    env = os.environ if environ is None else environ
    path = kernel_cache_dir(package_dir, dict(env))
    env["NUMBA_CACHE_DIR"] = path
    numba = sys.modules.get("numba")
    if numba is not None and env is os.environ:
        numba.config.CACHE_DIR = path
    return path


def _is_kernel_dir(path: Path) -> bool:
    """Whether ``path`` is a directory named as :func:`kernel_cache_dir` names one."""
    digest = path.name[len(_TAG):]
    return (path.name.startswith(_TAG) and len(digest) == 16
            and all(ch in "0123456789abcdef" for ch in digest) and path.is_dir()
            and not path.is_symlink())


def stale_kernel_dirs(current: str | os.PathLike[str]) -> list[Path]:
    """The source-keyed kernel directories beside ``current`` that no source here uses.

    Parameters
    ----------
    current
        The directory of this package's sources (:func:`kernel_cache_dir`).

    Returns
    -------
    list of Path
        The siblings of ``current`` named ``gyro-ident-<16 hex digits>``, except the
        :data:`KEEP_OTHER_DIRS` most recently modified: each edit of the numerical core
        leaves the kernels of the sources before it there (tens of MB each), and nothing
        else writes such names.
    """
    here = Path(current).absolute()
    try:  # one removed meanwhile (another warm-up beside this one): none judged now
        others = [p for p in here.parent.iterdir() if p != here and _is_kernel_dir(p)]
        others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    return others[KEEP_OTHER_DIRS:]


def remove_stale_kernel_dirs(current: str | os.PathLike[str]) -> tuple[int, int]:
    """Remove :func:`stale_kernel_dirs` of ``current``; (directories removed, bytes).

    Only compiled kernels are removed (numba compiles them again where sources that use
    them come back); a directory that cannot be removed is left as it is."""
    import shutil

    removed, size = 0, 0
    for path in stale_kernel_dirs(current):
        try:
            nbytes = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
            shutil.rmtree(path)
        except OSError:
            continue
        removed, size = removed + 1, size + nbytes
    return removed, size


def _index_path(kernel: object) -> str | None:
    """The cache index file of a cached numba dispatcher; None for anything else."""
    cache = getattr(kernel, "_cache", None)
    cache_file = getattr(cache, "_cache_file", None)
    path = getattr(cache_file, "_index_path", None)
    return path if isinstance(path, str) else None


def uncached_kernels(kernels: Iterable[object]) -> list[str]:
    """Qualified names of the kernels with no cache index on disk.

    Parameters
    ----------
    kernels : iterable of numba dispatchers
        ``numba.njit(cache=True)`` functions (compiled or not); other objects are skipped.

    Returns
    -------
    list of str
        ``module.qualname`` of each kernel whose cache index file does not exist: empty
        when every one has been compiled and cached on this machine.
    """
    missing = []
    for kernel in kernels:
        path = _index_path(kernel)
        if path is not None and not os.path.exists(path):
            func = getattr(kernel, "py_func", kernel)
            missing.append(f"{getattr(func, '__module__', '?')}."
                           f"{getattr(func, '__qualname__', repr(func))}")
    return missing


def compile_notice(kernels: Iterable[object]) -> str | None:
    """The one line a command prints before it compiles, or None when all is cached.

    Parameters
    ----------
    kernels : iterable of numba dispatchers
        The kernels the command's warm-up always compiles.
    """
    missing = uncached_kernels(kernels)
    if not missing:
        return None
    return (f"compiling numerical kernels ({len(missing)} not in numba's cache: the first "
            "run on this machine takes about half a minute on two cores; cached afterwards)")

"""The package's files: bounded reads of small YAML files, JSON-ready values, and atomic writes
(a kill leaves either the old file, or folder, or the new one, never half of it).

Of the package only :mod:`bhr6p_jax.errors` is imported here, so that every layer can read and
write files without an import cycle.
"""
from __future__ import annotations

import ctypes
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from bhr6p_jax.errors import ConfigError

# Every YAML file this package reads is a few kilobytes; a larger one is a wrong file, refused
# by its size before it is read and parsed.
MAX_FILE_BYTES = 4 << 20


def read_text(path: str | Path, what: str = "config file") -> str:
    """The text of a small UTF-8 file, or :class:`ConfigError` saying in one line why not.

    The error names the file, never its contents (a wrong file may hold anything).
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p} is a folder, not a file")
    if not p.is_file():
        raise ConfigError(f"{what} not found: {p}" if not p.exists() else f"{what} {p} is not a regular file")
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(f"{what} {p} has {size / 2**20:.1f} MiB, more than a YAML file of "
                              f"this kind ever needs ({MAX_FILE_BYTES >> 20} MiB at most)")
        raw = p.read_bytes()
    except OSError as err:
        raise ConfigError(f"{what} {p} cannot be read ({err.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {p} is not a text file (expected UTF-8 YAML)") from None
    if "\x00" in text:
        raise ConfigError(f"{what} {p} is not a text file (it holds NUL bytes)")
    return text


def load_yaml(path: str | Path, what: str = "config file") -> dict:
    import yaml

    p = Path(path)
    text = read_text(p, what)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        line = getattr(getattr(err, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise ConfigError(f"{p}: not valid YAML{where}") from None
    except RecursionError:
        raise ConfigError(f"{p}: nested too deeply to be a {what}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p}: expected a mapping of sections at the top level")
    return dict(data)


def jsonable(value: Any) -> Any:
    """``value`` as data that ``json.dumps`` writes as strict JSON.

    Mappings become dicts with string keys, tuples and NumPy arrays (nested) lists, NumPy
    scalars Python ones, and a non-finite number (a NaN, the infinite fall time of a world that
    never fell) ``None``, i.e. ``null``: JSON has no such numbers, and ``json.dumps`` would write
    ``NaN``, which strict readers refuse.  Anything else is returned as it is.
    """
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    # bool before the numbers: it is an int, and NumPy's is neither
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_file(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, fsync, rename (parents are created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_folder(path: str | Path, flag: str = "--out") -> None:
    """Refuse, before any work is done, an output folder that is a file or cannot be made."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag}: {p} is a file, not a folder")
    ancestor = _existing_ancestor(p if p.exists() else p.parent)
    if not ancestor.is_dir():
        raise ConfigError(f"{flag}: {ancestor} is a file, so {p} cannot be made")
    # Writing is tried rather than read from the permission bits: those say nothing to root,
    # nor about a read-only file system.
    try:
        probe = tempfile.mkdtemp(dir=ancestor, prefix=".bhr6p-probe-")
        os.rmdir(probe)
    except OSError as err:
        raise ConfigError(f"{flag}: cannot write in {ancestor} ({err.strerror})") from None


def check_out_dir(path: str | Path, overwrite: bool, flag: str = "--out",
                  replaceable: Callable[[Path], bool] | None = None, what: str = "results") -> None:
    """:func:`check_folder`, for a folder that :func:`write_folder` replaces as a whole.

    Its parent must be writable too; a non-empty folder is refused unless ``overwrite``, and
    then also unless ``replaceable(path)`` says that it holds ``what`` (so that ``--overwrite``
    never replaces an unrelated folder).
    """
    p = Path(path)
    check_folder(p, flag)
    if p.is_dir():
        check_folder(p.absolute().parent, flag)
        try:
            empty = next(p.iterdir(), None) is None
        except OSError as err:
            raise ConfigError(f"{flag}: {p} cannot be read ({err.strerror})") from None
        if not empty:
            if not overwrite:
                raise ConfigError(f"{flag}: {p} is not empty (pass --overwrite to replace it)")
            if replaceable is not None and not replaceable(p):
                raise ConfigError(f"{flag}: {p} holds files that are not {what}'s; --overwrite replaces only "
                                  f"{what}'s folder")


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2``); False where the system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_folder(path: str | Path, files: Mapping[str, bytes]) -> None:
    """Write ``files`` (name -> bytes) as the folder ``path``: all of them, or none.

    They are written into a temporary folder beside ``path``, which then takes its place; an
    existing ``path`` (checked by :func:`check_out_dir`) is swapped out in the same step where
    the system allows it, else renamed aside just before, and removed only after.
    """
    path = Path(path).absolute()  # "." has no name to put a temporary folder beside
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.new-"))
    try:
        for name, data in files.items():
            _write_file(tmp / name, data)
        os.chmod(tmp, 0o777 & ~_umask())
        _fsync_dir(tmp)
        if not path.exists():
            os.rename(tmp, path)
        elif _exchange(tmp, path):
            shutil.rmtree(tmp)  # the old folder, now under the temporary name
        else:
            old = path.with_name(f".{path.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old)
        _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

"""Files: atomic writes (results already on disk are never half-overwritten), reading
TOML, JSON and .npz with errors that name the file, and JSON-safe values."""
from __future__ import annotations

import errno
import fcntl
import math
import os
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path

import tomllib

import numpy as np

from jcount import JcountError


def writable_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """Check before any work that folder ``path`` can be written, creating nothing: it
    is a folder or does not exist yet, and a file can be made in it (or in the nearest
    folder above it that exists, where it will be made): a probe file, removed at once.
    Permission bits alone do not say it (root writes through them; a read-only mount or
    /proc refuses root too)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise JcountError(f"{what} {str(path)!r} is not writable: it is a file, not a folder")
    here = path
    while not here.exists():
        if here.parent == here:
            break
        here = here.parent
    if not here.is_dir():
        raise JcountError(f"{what} {str(path)!r} is not writable: {str(here)!r} is a file")
    try:
        fd, probe = tempfile.mkstemp(prefix=".jcount-probe-", dir=here)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise JcountError(f"{what} {str(path)!r} is not writable: {e.strerror} "
                          f"({str(here)!r})") from None
    return path


def writable_path(path: str | os.PathLike, what: str = "output") -> Path:
    """Check before any work that ``path`` can be written: its folder exists or can be
    made, is a folder, and ``path`` is not a folder."""
    path = Path(path)
    if path.is_dir():
        raise JcountError(f"{what} path {str(path)!r} is a directory, not a file")
    writable_dir(path.parent, f"{what} path {str(path)!r}: folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JcountError(f"{what} path {str(path)!r} is not writable: {e.strerror}") from None
    return path


def _flock_holder(fd: int) -> str:
    """The pid holding an ``flock`` on the file open at ``fd``, from /proc/locks (Linux),
    or "?"."""
    st = os.fstat(fd)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        for line in Path("/proc/locks").read_text().splitlines():
            fields = line.split()
            if "FLOCK" in fields and dev in fields:
                return fields[fields.index(dev) - 1]
    except OSError:
        pass
    return "?"


class InUse(JcountError):
    """``exclusive``'s refusal: another process holds the lock."""


@contextmanager
def exclusive(path: str | os.PathLike, what: str):
    """Hold an advisory ``flock`` on ``path`` (a folder, or a lock file made if missing)
    for the block, or refuse at once naming the process that holds it. A folder's lock
    writes nothing into it. The kernel drops a lock when its process dies, so a killed
    holder's lock is free again (nothing stale to recognise); a lock file stays: removing
    it would let two processes hold one name through two files."""
    path = Path(path)
    if path.is_dir():
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise InUse(f"{what} is in use by process {_flock_holder(fd)} (it holds "
                        f"{path}); wait for it to end, or stop it") from None
        yield
    finally:
        os.close(fd)                    # releases the lock


# What a file is, by its name, for the message of a write the disk refused.
_WHAT = (("checkpoint", "a checkpoint"), ("config.toml", "the run's config"),
         ("metrics.npz", "the run's metrics"), ("summary.json", "the run's summary"))
_FULL = (errno.ENOSPC, errno.EDQUOT)


def _what(path: Path) -> str:
    for part, what in _WHAT:
        if part in path.name:
            return what
    if path.parent.parent.name == "final":
        return "a final network (the cache)"
    if path.parent.parent.name == "pretrained":
        return "a pre-trained network (the cache)"
    return "a result"


def disk_full(path: Path, e: OSError) -> JcountError:
    """The one-line error of a write the disk refused (full, or over a quota)."""
    return JcountError(
        f"the disk is full: could not write {_what(path)}, {path} ({e.strerror}); "
        f"nothing was half-written (what was there before is as it was): free some space "
        f"and run the same command with --resume to continue")


@contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path`` (same suffix) and move it onto ``path`` only
    when the block succeeds; on failure the temporary file is removed. A full disk is a
    ``JcountError`` naming the file (``disk_full``)."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix,
                                   dir=path.parent)
    except OSError as e:
        if e.errno in _FULL:
            raise disk_full(path, e) from None
        raise
    os.close(fd)
    try:
        yield Path(tmp)
        # mkstemp makes the file 0600; a result gets the mode any file the user writes
        # gets (0666 less the umask), so others on a shared machine can read it
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        if e.errno in _FULL:
            raise disk_full(path, e) from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def code_commit() -> str | None:
    """The git commit of the jcount code that is running (with "+dirty" when its tracked
    files differ from it), written into every summary so a result names the code that
    made it; None outside a git checkout."""
    import subprocess
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "-uno",
                                "--", "jcount"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip()[:12] + ("+dirty" if dirty.stdout.strip() else "")


def _read(path, what: str, parse, errors: tuple, kind: str):
    name = f"{what} {path}".strip()
    try:
        return parse(Path(path).read_text())
    except FileNotFoundError:
        raise JcountError(f"{name} does not exist") from None
    except errors as e:
        raise JcountError(f"{name} is not valid {kind} ({e}): it is corrupt or was cut "
                          f"short") from None


def read_toml(path: str | os.PathLike, what: str = "") -> dict:
    """The TOML file at ``path``; a missing or malformed file is a ``JcountError`` naming
    it (``what``: "sweep file", "config file", ...)."""
    return _read(path, what, tomllib.loads, (tomllib.TOMLDecodeError, UnicodeDecodeError),
                 "TOML")


def read_json(path: str | os.PathLike, what: str = ""):
    """The JSON file at ``path``; a missing or malformed file is a ``JcountError`` naming
    it."""
    import json
    return _read(path, what, json.loads, (json.JSONDecodeError, UnicodeDecodeError), "JSON")


def save_npz(path: Path, arrays: dict, compress: bool = False) -> None:
    """Write ``arrays`` as an .npz, atomically; ``compress``: zip-deflated (a run's
    committed metrics; checkpoints, written every few minutes, are not). A value is an
    array (numpy, JAX) or a function of no arguments that makes one; each is made and
    copied to the host when written, one at a time, so a checkpoint's write holds one
    leaf's copy, not a second copy of every run's state. The layout is ``np.savez``'s
    (``np.load`` reads it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    how = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", how, allowZip64=True) as z:
        for name, value in arrays.items():
            a = host_array(value() if callable(value) else value)
            with z.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, a, allow_pickle=False)
            del a


def host_array(value) -> np.ndarray:
    """``value`` as a numpy array; a JAX array's copy is made from its shards, so it is
    not kept on the array (``np.asarray`` of a JAX array keeps its host copy as long as
    the array lives: a checkpoint would hold a second copy of every run's state until
    the next chunk replaced them)."""
    shards = getattr(value, "addressable_shards", None)
    if shards is None:
        return np.asanyarray(value)
    out = np.empty(value.shape, value.dtype)
    for shard in shards:
        out[shard.index] = np.asarray(shard.data)
    return out


def load_npz(path: Path, what: str, advice: str = "delete it to start over"
             ) -> dict[str, np.ndarray]:
    """The arrays of the .npz file at ``path``; a missing, truncated or foreign file is a
    ``JcountError`` naming it, with ``advice`` (what the user can do about it)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single array, not an .npz archive")
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise JcountError(f"{what} {path} does not exist") from None
    except Exception as e:  # noqa: BLE001  (BadZipFile, ValueError, OSError, EOFError...)
        # numpy's own text may advise loading the file with pickles allowed: not ours
        raise JcountError(f"{what} {path} is corrupt, cut short or not a jcount .npz file "
                          f"({type(e).__name__}); {advice}") from None


def json_safe(x):
    if isinstance(x, np.generic):           # a numpy scalar (np.bool_, np.float64, ...)
        return json_safe(x.item())
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x

"""Files in and out: the one home of reading untrusted files, atomic writes,
output directories and JSON encoding.

* `read_input` reads a scenario or vehicle file: a regular file only (a
  directory, FIFO, device or symlink loop is named as such, never opened for
  reading in a way that could block), at most `INPUT_MAX_BYTES`, strict UTF-8,
  parsed as TOML with nesting errors reported, not raised as tracebacks.
* `atomic_write` writes under a unique temporary name in the target's
  directory and renames it into place: a reader never sees half a file, two
  writers never share a temporary, and a failed write leaves no temporary.
* `output_dir` checks that a directory can be used for results and holds an
  exclusive lock on it for the duration of a run (`fcntl.flock` on
  ``.auvsym.lock``, which names the holder's pid); the kernel releases the
  lock when the holder dies, so a crashed run never blocks the next one. It
  keeps the directory open: `atomic_write`, `open_append` and `remove` work
  through that descriptor, so no file is written through a link auvsym did
  not create, even if the directory's name is swapped during the run.
"""

import contextlib
import errno
import fcntl
import hashlib
import json
import math
import os
import re
import secrets
import stat
import threading
import tomllib
from pathlib import Path

import numpy as np

from .errors import AuvsymRuntimeError, OutputError
from .validation import short_repr

__all__ = ["INPUT_MAX_BYTES", "LOCK_NAME", "DEFAULT_ROOT", "read_input", "atomic_write", "output_dir",
           "sha256_file", "json_text", "plain", "digest", "open_append", "remove"]

#: Largest scenario or vehicle file read, in bytes.
INPUT_MAX_BYTES = 4 * 1024 * 1024
#: The lock file of an output directory.
LOCK_NAME = ".auvsym.lock"
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
#: held directory (absolute path) -> [lock fd, times this process holds it, the path, the directory's
#: fd, its (st_dev, st_ino)]
_HELD, _HELD_LOCK = {}, threading.Lock()

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode):
    for test, what in _KINDS:
        if test(mode):
            return what
    return "not a regular file"


def read_input(path, src, error_cls):
    """Read and parse an untrusted TOML file.

    Parameters
    ----------
    path : str or pathlib.Path
    src : str
        How the file is named in messages.
    error_cls : type
        ``error_cls(source, key, value, reason)`` is raised on any problem,
        with key ``"<file>"``.

    Returns
    -------
    dict
    """
    def fail(reason):
        return error_cls(src, "<file>", str(path), reason)

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise fail(_open_reason(exc)) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise fail(f"is {_kind(info.st_mode)}, not a regular file")
        if info.st_size > INPUT_MAX_BYTES:
            raise fail(f"is {info.st_size} bytes; a scenario or vehicle file may have at most "
                       f"{INPUT_MAX_BYTES} bytes")
        with os.fdopen(os.dup(fd), "rb") as f:
            raw = f.read(INPUT_MAX_BYTES + 1)
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(raw) > INPUT_MAX_BYTES:
        raise fail(f"has more than {INPUT_MAX_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise fail(f"is not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise fail(f"invalid TOML: {exc}") from None
    except ValueError as exc:  # an integer of more digits than Python converts (4300)
        raise fail(f"invalid TOML value: {exc}") from None
    except RecursionError:
        raise fail("invalid TOML: nested too deeply") from None


def _open_reason(exc):
    if exc.errno == errno.ENOENT:
        return "no such file"
    if exc.errno == errno.ELOOP:
        return "is a symbolic link loop"
    if exc.errno == errno.EACCES:
        return "permission denied"
    if exc.errno == errno.ENOTDIR:
        return "a component of the path is not a directory"
    if exc.errno == errno.ENAMETOOLONG:
        return "the path is too long"
    return f"cannot open: {exc.strerror or exc}"


def atomic_write(path, content):
    """Write `content` to `path` atomically.

    In an output directory this process holds (`output_dir`), every step
    goes through the directory's own descriptor, opened when it was locked
    (``openat``, ``renameat``): the temporary is created there with
    ``O_EXCL | O_NOFOLLOW``, its mode set on the open file, and it is renamed
    into place there, so that nothing is written through a link and nothing
    lands in another directory, even if the directory's name is swapped for a
    link while the file is written (then the write is refused). Elsewhere
    (the compile cache) the same by path.

    Parameters
    ----------
    path : str or pathlib.Path
    content : str, bytes or callable
        Text (UTF-8), bytes, or ``content(file)`` writing to a binary file.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    auvsym.errors.AuvsymRuntimeError
        If writing fails (disk full, directory read-only, file too large,
        the directory replaced during the run); the temporary file is
        removed and `path` is left as it was.
    """
    path = Path(path)
    held = _held(path.parent)
    dirfd = held[3] if held else None
    try:
        fd, tmp = _temporary(path, dirfd)
    except OSError as exc:
        raise AuvsymRuntimeError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(content):
                content(f)
            else:
                f.write(content.encode() if isinstance(content, str) else content)
            f.flush()
            os.fsync(f.fileno())
            os.fchmod(f.fileno(), 0o644)  # on the open file: a name swapped for a link changes nothing
            written = os.fstat(f.fileno())
        now = os.stat(tmp, dir_fd=dirfd, follow_symlinks=False)  # still the file written, not a link put there?
        if (now.st_dev, now.st_ino) != (written.st_dev, written.st_ino):
            raise AuvsymRuntimeError(f"cannot write {path}: its temporary was replaced by another file or a link "
                                     f"while it was written (another process writes in this directory)")
        if held:
            _check_identity(path.parent, held[4])
        os.replace(tmp, path.name if held else path, src_dir_fd=dirfd, dst_dir_fd=dirfd)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp, dir_fd=dirfd)  # a link is removed itself, never what it points to
        if isinstance(exc, OSError):
            raise AuvsymRuntimeError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
    return path


#: The temporaries auvsym writes, and the only names its clean-up removes.
_TEMPORARY = re.compile(r"\.auvsym-tmp\..+\.[0-9a-f]{16}|\.auvsym-write-test\.[0-9a-f]{16}")


def _temporary(path, dirfd=None, probe=False):
    """``(fd, name)`` of a fresh temporary next to `path` (``O_EXCL |
    O_NOFOLLOW``, mode 0600), named by `_TEMPORARY`: in the directory of
    `dirfd` by its name, else by its path."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | _CLOEXEC
    for _ in range(100):
        name = (f".auvsym-write-test.{secrets.token_hex(8)}" if probe
                else f".auvsym-tmp.{path.name}.{secrets.token_hex(8)}")
        target = name if dirfd is not None else str(path.parent / name)
        try:
            return os.open(target, flags, 0o600, dir_fd=dirfd), target
        except FileExistsError:
            continue
    raise FileExistsError(errno.EEXIST, "no free temporary name")


def remove(path):
    """Remove `path` if it exists (through its held directory's descriptor,
    as `atomic_write` writes); a link is removed itself."""
    path = Path(path)
    held = _held(path.parent)
    with contextlib.suppress(FileNotFoundError):
        if held:
            _check_identity(path.parent, held[4])
            os.unlink(path.name, dir_fd=held[3])
        else:
            os.unlink(path)


def _held(directory):
    """The `_HELD` entry of `directory` if this process holds it, else None."""
    with _HELD_LOCK:
        return _HELD.get(_key(directory))


def _key(path):
    """How a held directory is known: its absolute path, links not resolved
    (a name swapped for a link must not resolve to the directory it names)."""
    return os.path.abspath(path)


def _check_identity(directory, identity):
    """Raise `AuvsymRuntimeError` unless `directory` still names the directory
    of `identity` ``(st_dev, st_ino)``, the one locked."""
    try:
        info = os.lstat(directory)
    except OSError:
        info = None
    if info is None or (info.st_dev, info.st_ino) != identity:
        raise AuvsymRuntimeError(f"output directory {short_repr(str(directory))}: was replaced during the run "
                                 f"(not the directory auvsym locked); nothing more is written there")


def sha256_file(path):
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


#: The default output tree (``auvsym-out/<scenario>/<command>``).
DEFAULT_ROOT = "auvsym-out"


def _own(path):
    """The trailing components of `path` that auvsym names itself and opens
    without following a link: the directory itself, every component below an
    output directory this process holds (a report's ``simulation/``), and
    every component of a path in the default tree (`DEFAULT_ROOT`). Returns
    ``(entry, own)``: the held ancestor's `_HELD` entry (or None) and those
    components."""
    parts = path.parts
    if not path.is_absolute() and parts and parts[0] == DEFAULT_ROOT:
        return None, list(parts)
    with _HELD_LOCK:
        for k in range(1, len(parts)):
            entry = _HELD.get(_key(Path(*parts[:k])))
            if entry is not None:
                return entry, list(parts[k:])
    return None, list(parts[-1:])


def _open_dir(path, option):
    """Create (as needed) and open `path` as a directory: the user's part of
    the path by name, every component auvsym names (`_own`) with ``mkdirat``
    and ``openat(O_NOFOLLOW)`` from the one before. Returns its fd."""
    name = short_repr(str(path))
    entry, own = _own(path)
    flags = os.O_RDONLY | os.O_DIRECTORY | _CLOEXEC
    user = Path(*path.parts[:len(path.parts) - len(own)]) if len(own) < len(path.parts) else Path(".")
    try:
        if entry is not None:
            _check_identity(Path(entry[2]), entry[4])
            fd = os.dup(entry[3])
        else:
            user.mkdir(parents=True, exist_ok=True)
            fd = os.open(user, flags)
    except AuvsymRuntimeError as exc:
        raise OutputError(str(exc)) from None
    except OSError as exc:
        raise OutputError(f"{option} {name}: cannot be used ({exc.strerror or exc})") from None
    here = Path(entry[2]) if entry is not None else user
    for comp in own:
        here = here / comp
        try:
            with contextlib.suppress(FileExistsError):
                os.mkdir(comp, 0o755, dir_fd=fd)
            nfd = os.open(comp, flags | os.O_NOFOLLOW, dir_fd=fd)
        except OSError as exc:  # Linux says ENOTDIR, not ELOOP, for a link opened O_DIRECTORY | O_NOFOLLOW
            with contextlib.suppress(OSError):
                if stat.S_ISLNK(os.stat(comp, dir_fd=fd, follow_symlinks=False).st_mode):
                    exc.errno = errno.ELOOP
            what = {errno.ELOOP: "is a symbolic link, which auvsym never writes through; name the directory it "
                                 "points to, or remove the link",
                    errno.ENOTDIR: "exists and is not a directory"}.get(exc.errno, f"cannot be used ({exc.strerror})")
            raise OutputError(f"{option} {name}: {short_repr(str(here))} {what}") from None
        finally:
            os.close(fd)
        fd = nfd
    return fd


def _check_writable(fd, path, option):
    """Create and remove a probe file in the directory of `fd`."""
    try:
        probe, name = _temporary(Path(path) / "x", fd, probe=True)
        os.close(probe)
        os.unlink(name, dir_fd=fd)
    except OSError as exc:
        raise OutputError(f"{option} {short_repr(str(path))}: cannot write there ({exc.strerror or exc})") from None


@contextlib.contextmanager
def output_dir(path, option="output directory"):
    """Use `path` as an output directory, holding its lock.

    Creates the directory, checks that it is writable and takes an exclusive
    lock; a second run on the same directory is refused while the first
    holds it. Re-entrant: a process that holds the lock may enter again.
    The directory stays open while it is held: `atomic_write`, `open_append`
    and `remove` work through that descriptor.

    Parameters
    ----------
    option : str
        How the directory is named in messages.

    Yields
    ------
    pathlib.Path

    Raises
    ------
    auvsym.errors.OutputError
        Not a directory, a symbolic link, not writable, or locked by another
        run (the message names the holder's pid).
    """
    path = Path(path)
    key = _key(path)
    with _HELD_LOCK:  # re-entrant within this process (flock is per open file)
        held = _HELD.get(key)
        if held is not None:
            held[1] += 1
    if held is None:
        dirfd = _open_dir(path, option)
        try:
            _check_writable(dirfd, path, option)
            info = os.fstat(dirfd)
            fd = _lock(path, dirfd, option)
        except BaseException:
            os.close(dirfd)
            raise
        with _HELD_LOCK:
            _HELD[key] = [fd, 1, key, dirfd, (info.st_dev, info.st_ino)]
        _remove_stale_temporaries(dirfd)
    try:
        yield path
    finally:
        with _HELD_LOCK:
            entry = _HELD[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _HELD[key]
                os.close(entry[0])  # releases the lock
                os.close(entry[3])


def _lock(path, dirfd, option):
    """Open `LOCK_NAME` in the directory of `dirfd` and take its exclusive
    lock; the open fd.

    The lock file is opened without following a link (``O_NOFOLLOW``) and
    must be a regular file with one name: a planted symbolic or hard link is
    refused, never truncated or written through."""
    try:
        fd = os.open(LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | _CLOEXEC, 0o644,
                     dir_fd=dirfd)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OutputError(f"{option} {str(path)!r}: its lock file {LOCK_NAME} is a symbolic link, which "
                              f"auvsym never writes through; remove it") from None
        raise OutputError(f"{option} {str(path)!r}: cannot create the lock file ({exc.strerror})") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        what = _kind(info.st_mode) if not stat.S_ISREG(info.st_mode) else f"a file with {info.st_nlink} hard links"
        raise OutputError(f"{option} {str(path)!r}: its lock file {LOCK_NAME} is {what}, which auvsym never "
                          f"writes to; remove it")
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        holder = holder if holder.isdigit() else "unknown"  # a pid, or nothing from the file reaches the terminal
        raise OutputError(f"{option} {str(path)!r}: in use by another auvsym run (pid {holder}); "
                          f"wait for it to finish or choose another output directory") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def _remove_stale_temporaries(dirfd):
    """Remove the temporaries a killed run left in the directory of `dirfd`
    (`_TEMPORARY`: ``.auvsym-tmp.<name>.<16 hex digits>``, names no other
    program writes): the caller holds the directory's lock, so no other run
    is writing one. Directories are left; ``unlink`` removes a link itself,
    never what it points to."""
    with contextlib.suppress(OSError), os.scandir(dirfd) as entries:
        for entry in entries:
            if _TEMPORARY.fullmatch(entry.name) and not entry.is_dir(follow_symlinks=False):
                with contextlib.suppress(OSError):
                    os.unlink(entry.name, dir_fd=dirfd)


def open_append(path):
    """A file descriptor of `path` opened for appending, never through a link
    (``O_NOFOLLOW``, through its held directory's descriptor as
    `atomic_write`; a file with another hard link is refused too).

    Raises
    ------
    auvsym.errors.AuvsymRuntimeError
    """
    path = Path(path)
    held = _held(path.parent)
    try:
        if held:
            _check_identity(path.parent, held[4])
        fd = os.open(path.name if held else path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | _CLOEXEC,
                     0o644, dir_fd=held[3] if held else None)
    except OSError as exc:
        raise AuvsymRuntimeError(f"cannot write {path}: {exc.strerror or exc}") from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        raise AuvsymRuntimeError(f"cannot write {path}: not a regular file with one name (a link?)")
    return fd


def plain(obj):
    """`obj` as plain JSON data: NumPy scalars and arrays to Python numbers and
    lists, tuples to lists, non-finite floats to None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str):
        return obj
    return str(obj)


def digest(obj):
    """SHA-256 (hex) of the canonical JSON of `obj` (sorted keys, no spaces):
    the content identity of scenarios and vehicles."""
    blob = json.dumps(plain(obj), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def json_text(obj, indent=2, sort_keys=False):
    """Strict JSON text of `obj` (through `plain`), ending in a newline."""
    return json.dumps(plain(obj), indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n"

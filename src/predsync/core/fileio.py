"""File output: checked before a run, written atomically, never half written.

Everything predsync writes (scenario files, result files, tables, figures, study parts)
goes through :func:`write_atomic` or :func:`atomic_path`: the data is written to a
temporary file in the target's folder, flushed, then renamed over the target. A reader
never sees a half-written file, and an interrupted write leaves the target as it was.

Commands check their output paths *before* they start working, with
:func:`check_output_paths` (files) and :func:`check_output_dir` (folders). Refused, each
with one line naming the option:

* an output path that is an input of the same command (``run s.toml --out s.toml``);
* two outputs on one path (``--out a.nc --csv a.nc``);
* an existing path that is not a regular file (a directory, a device node such as
  ``/dev/full``, a FIFO or socket): predsync replaces files by renaming, and never
  replaces what is not a regular file;
* an existing file that is read-only, a folder that cannot be written, a parent that is
  a file.

A missing parent folder is created (like ``mkdir -p``), when the file is written. Errors
while writing (a full disk, a read-only file system, ...) become :class:`OutputError`,
one line naming the path.

Temporary files are named ``.<name>.tmp<pid>-<random><suffix>`` beside the target. They are
removed on any exception, including ``KeyboardInterrupt`` (Ctrl-C) and the CLI's SIGTERM
(:class:`~predsync.core.errors.Terminated`). A ``SIGKILL`` cannot be caught: the temporary files
it leaves are removed by the next write into the same folder (:func:`sweep_stale_temps`),
when their process is gone and they are older than the current run.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

from predsync.core.errors import OutputError

__all__ = [
    "write_atomic",
    "atomic_path",
    "check_output_paths",
    "check_output_dir",
    "sweep_stale_temps",
    "TEMP_PATTERN",
    "describe_os_error",
]

#: our temporary files: ``.<name>.tmp<pid>-<8 characters of mkstemp><suffix of name>``
TEMP_PATTERN = re.compile(r"^\.(?P<name>.+)\.tmp(?P<pid>\d+)-[a-z0-9_]{8}(?P<suffix>.*)$")

#: when this process started writing (temporary files older than this can be stale)
_START = time.time()
#: folders already swept by this process
_SWEPT: set[str] = set()


def _file_mode() -> int:
    """``0o666`` less the process umask: the mode ``open()`` would give a new file."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _reason(exc: OSError) -> str:
    """``"No space left on device"`` (the OS's words, never a traceback)."""
    return exc.strerror or type(exc).__name__


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    except OSError:
        return True
    return True


def sweep_stale_temps(folder: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary files a killed predsync process left in ``folder``.

    Only files named by :data:`TEMP_PATTERN` whose suffix matches their target's, whose
    process is gone and which are older than this process's first write are removed;
    nothing else is touched. Errors are ignored (the sweep is a courtesy).

    Returns
    -------
    list of Path
        The files removed.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> stale = d / ".run.nc.tmp999999999-abcd1234.nc"  # no such process
    >>> _ = stale.write_text("half a file")
    >>> os.utime(stale, (0, 0))
    >>> _ = (d / ".hidden-but-not-ours.nc").write_text("x")
    >>> [p.name for p in sweep_stale_temps(d)]
    ['.run.nc.tmp999999999-abcd1234.nc']
    >>> sorted(p.name for p in d.iterdir())
    ['.hidden-but-not-ours.nc']
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = TEMP_PATTERN.match(entry.name)
        if m is None or m["suffix"] != Path(m["name"]).suffix:
            continue
        try:
            st = entry.stat(follow_symlinks=False)
            if not stat.S_ISREG(st.st_mode) or st.st_mtime >= _START or _alive(int(m["pid"])):
                continue
            os.unlink(entry.path)
            removed.append(Path(entry.path))
        except OSError:
            continue
    return removed


def _mkdirs(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{folder}: cannot create the folder: a file has that name") from None
    except OSError as exc:
        raise OutputError(f"{folder}: cannot create the folder ({_reason(exc)})") from None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed to ``path``.

    For writers that want a file name (``DataFrame.to_parquet``, ``Figure.savefig``).
    On an exception (also Ctrl-C) the temporary file is removed and ``path`` is left as
    it was. Missing parent folders are created. An ``OSError`` of the write (a full disk,
    a read-only file system, no permission) becomes one-line :class:`OutputError`.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "a.txt").read_text()
    'hello'
    >>> sorted(p.name for p in d.iterdir())  # no temporary file left
    ['a.txt']
    """
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise OutputError(f"{path} is a broken symbolic link; refusing to replace it")
    if path.exists() and not path.is_file():
        raise OutputError(f"{_kind(path)}, not a regular file; refusing to replace it")
    _mkdirs(path.parent)
    folder = str(path.parent.resolve())
    if folder not in _SWEPT:
        _SWEPT.add(folder)
        sweep_stale_temps(folder)
    try:
        fd, tmp = tempfile.mkstemp(
            dir=path.parent, prefix=f".{path.name}.tmp{os.getpid()}-", suffix=path.suffix
        )
        os.close(fd)
        os.chmod(tmp, _file_mode())  # mkstemp makes 0600; give what open() would
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({_reason(exc)})") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write ``data`` (text or bytes) to ``path`` atomically (temp file, fsync, rename).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "sub" / "x.json"
    >>> write_atomic(p, '{"a": 1}')
    >>> p.read_text()
    '{"a": 1}'
    """
    with atomic_path(path) as tmp:
        mode = "wb" if isinstance(data, bytes) else "w"
        with open(tmp, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


# --------------------------------------------------------------------------- checks


def _kind(p: Path) -> str:
    """What a non-regular path is: ``"/dev/full is a character device"``."""
    try:
        mode = p.stat().st_mode
    except OSError:
        return f"{p} cannot be examined"
    for test, what in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return f"{p} is {what}"
    return f"{p} is not a regular file"


def _same(a: Path, b: Path) -> bool:
    """Whether two paths name one file (also through links), existing or not."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def _probe(option: str, p: Path) -> None:
    """Create and remove a temporary file where ``p`` will be written (or its nearest
    existing ancestor): the only test that tells what the file system will allow
    (permission bits do not bind root; ``/proc`` or a read-only mount refuse anyway)."""
    anc = p.parent
    while not anc.exists() and not anc.is_symlink():
        if anc.parent == anc:
            break
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{option}: cannot write {p}: {anc} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(dir=anc, prefix=f".{p.name}.tmp{os.getpid()}-", suffix=p.suffix)
    except OSError as exc:
        why = "read-only file system" if _read_only_fs(anc) else _reason(exc)
        where = "" if anc == p.parent else f" (creating the folder {p.parent})"
        raise OutputError(f"{option}: cannot write {p}{where}: {why}") from None
    os.close(fd)
    os.unlink(tmp)


def _read_only_fs(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _check_one(option: str, p: Path, *, folder: bool) -> None:
    if str(p) == "":
        raise OutputError(f"{option}: expected a path, got ''")
    if p.is_symlink() and not p.exists():
        raise OutputError(f"{option}: {p} is a broken symbolic link; refusing to replace it")
    if folder and p.exists():
        if not p.is_dir():
            raise OutputError(f"{option}: expected a directory, but {_kind_or_file(p)}")
        _probe(option, p / "probe")
        return
    if p.exists():
        if not p.is_file():
            raise OutputError(
                f"{option}: {_kind(p)}, not a regular file; predsync replaces only regular "
                "files (give a new path or a file's path)"
            )
        if p.stat().st_mode & 0o222 == 0:
            raise OutputError(f"{option}: {p} is read-only; refusing to replace it")
    _probe(option, p)


def _kind_or_file(p: Path) -> str:
    return f"{p} is a file" if p.is_file() else _kind(p)


def check_output_paths(
    outputs: Mapping[str, str | os.PathLike | None],
    inputs: Mapping[str, str | os.PathLike | None] | None = None,
) -> dict[str, Path]:
    """Check a command's output files before it starts; one line naming the option if not.

    Parameters
    ----------
    outputs : mapping ``{option: path or None}``
        E.g. ``{"--out": "run.nc", "--csv": None}``; ``None`` entries are skipped.
    inputs : mapping ``{name: path or None}``, optional
        The files the command reads (``{"SCENARIO": "s.toml"}``).

    Returns
    -------
    dict ``{option: Path}``
        The given outputs.

    Raises
    ------
    OutputError
        An output is an input, two outputs are one file, an output exists and is not a
        writable regular file, or its folder cannot be written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "s.toml").write_text("")
    >>> check_output_paths({"--out": d / "s.toml"}, {"SCENARIO": d / "s.toml"})
    ... # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.OutputError: --out: .../s.toml is SCENARIO, an input of this command; ...
    >>> check_output_paths({"--out": d / "a.nc", "--csv": d / "a.nc"})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.OutputError: --csv: .../a.nc is also the path of --out; expected ...
    >>> check_output_paths({"--out": "/dev/null"})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.OutputError: --out: /dev/null is a character device, not a regular ...
    """
    given = {opt: Path(p) for opt, p in outputs.items() if p is not None}
    ins = {name: Path(p) for name, p in (inputs or {}).items() if p is not None}
    seen: list[tuple[str, Path]] = []
    for opt, p in given.items():
        for name, q in ins.items():
            if _same(p, q):
                raise OutputError(
                    f"{opt}: {p} is {name}, an input of this command; refusing to overwrite "
                    "it (choose another output path)"
                )
        for other, q in seen:
            if _same(p, q):
                raise OutputError(
                    f"{opt}: {p} is also the path of {other}; expected a different path for "
                    "each output"
                )
        _check_one(opt, p, folder=False)
        seen.append((opt, p))
    return given


def check_output_dir(
    option: str,
    path: str | os.PathLike | None,
    inputs: Mapping[str, str | os.PathLike | None] | None = None,
) -> Path:
    """Check an output folder before a command starts (it is created if missing).

    Raises
    ------
    OutputError
        The path is missing, is not a folder, is an input, or cannot be written.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "afile"
    >>> _ = f.write_text("")
    >>> check_output_dir("--out", f)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    predsync.core.errors.OutputError: --out: expected a directory, but .../afile is a file
    """
    if path is None:
        raise OutputError(f"{option}: expected a directory path")
    p = Path(path)
    for name, q in (inputs or {}).items():
        if q is not None and _same(p, Path(q)):
            raise OutputError(f"{option}: {p} is {name}, an input of this command")
    _check_one(option, p, folder=True)
    return p


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError`` that escaped: ``"<file>: <reason>"``.

    Examples
    --------
    >>> import errno
    >>> describe_os_error(OSError(errno.ENOSPC, "No space left on device", "x.nc"))
    'x.nc: No space left on device'
    """
    name = exc.filename if exc.filename is not None else ""
    reason = _reason(exc)
    return f"{name}: {reason}" if name else reason

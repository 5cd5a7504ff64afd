"""Every export writes the same way: to a temporary name beside its path, then renames.

:func:`atomic_output` (one file) and :func:`atomic_folder` (a folder of files, such as a
LeRobot dataset) hand out a fresh temporary path in the destination's own folder, created
by this process (``mkstemp`` / ``mkdtemp``: nobody else can have put a link there), and
when the block succeeds ``os.replace`` it over the destination. ``rename`` replaces
whatever name is there, a symbolic link included, and never writes through it: the
link's target is untouched (issue 26, H5: ``export --csv`` used to open a link and
overwrite its target). On any error the temporary path is removed, so a failed export
leaves no partial file and an existing destination unchanged.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mmteleop.exceptions import MmteleopError, UsageError, one_line


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _folder_of(out: Path, what: str, error: type[MmteleopError]) -> Path:
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        problem = "is not a folder" if folder.exists() else "does not exist"
        raise error(f"cannot write {what} {out}: {folder} {problem}")
    return folder


@contextlib.contextmanager
def atomic_output(out: str | Path, what: str, *,
                  error: type[MmteleopError] = UsageError) -> Iterator[Path]:
    """A temporary file beside ``out``, renamed to ``out`` when the block succeeds.

    ``out`` may be a symbolic link (dangling or not): the link is replaced by the new
    file, its target stays as it was. The new file has the usual mode (``0666`` less the
    umask), not ``mkstemp``'s ``0600``.

    Args:
        out: The file to write.
        what: What is written, for the error line ("CSV", "HTML", "plot").
        error: The exception raised when ``out`` cannot be written.

    Raises:
        error: ``out`` is a folder, its folder does not exist or is not writable.
    """
    out = Path(out)
    if out.is_dir() and not out.is_symlink():
        raise error(f"cannot write {what} {out}: it is a folder, give a file name")
    folder = _folder_of(out, what, error)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=folder)
    except OSError as exc:
        raise error(f"cannot write {what} {out}: {one_line(exc)}") from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, out)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def check_folder_free(out: str | Path) -> None:
    """Raise UsageError unless :func:`atomic_folder` may put a folder at ``out``: it does
    not exist, is an empty folder, or is a symbolic link (which is replaced)."""
    out = Path(out)
    if not out.is_symlink() and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out} exists and is not an empty folder")


@contextlib.contextmanager
def atomic_folder(out: str | Path, what: str, *,
                  error: type[MmteleopError] = UsageError) -> Iterator[Path]:
    """A temporary folder beside ``out``, renamed to ``out`` when the block succeeds.

    ``out`` must not exist, be an empty folder, or be a symbolic link (which is replaced,
    its target left as it was); its parent folders are created. The new folder has the
    usual mode (``0777`` less the umask), not ``mkdtemp``'s ``0700``.

    Raises:
        UsageError: ``out`` exists and is neither an empty folder nor a link.
        error: the folder cannot be created or renamed.
    """
    out = Path(out)
    check_folder_free(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    except OSError as exc:
        raise error(f"cannot write {what} {out}: {one_line(exc)}") from None
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~_umask())
        if out.is_symlink():
            out.unlink()  # rename(2) cannot put a folder over a link: drop the link
        elif out.exists():
            out.rmdir()  # empty (checked above); rename(2) would do it, this says why not
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

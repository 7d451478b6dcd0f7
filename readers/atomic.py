"""Outputs put in place all or none: staged beside their targets, then renamed in together.

Every output of a command (the maps of a build, a simulated log and its true
path) goes through :func:`write_outputs`:

1. each output is written in full to a temporary beside its target (in the
   target's own folder, so a rename moves it in): a file given as bytes, or
   a file or folder a callback writes (a ROS 2 bag);
2. then, target by target, an existing target is moved aside and the staged
   output renamed into its place;
3. if anything fails, or a signal arrives, the outputs already placed are
   removed and the targets moved aside are put back: the user's files end as
   they were, and no partial or temporary file is left.

A run killed outright (``kill -9``) cannot clean up: the next run writing into
the same folder removes what it left (:func:`sweep_leftovers`), only entries
named as :func:`_stage` names them and older than the running process, and
puts back a target it had moved aside but not yet replaced.

A new output gets the mode ``open()`` (or ``mkdir()``) would give it, 0o666
(0o777) less the umask; a replaced one keeps its own.  An existing output is
never replaced without ``overwrite``, a file output never replaces a folder,
and a folder output replaces only what its ``replaceable`` check allows.
Errors are one line naming the output, never a temporary.

This module is the lowest layer's: the readers' log writers and the map
writers both use it.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from certgrid.readers.base import InputError

__all__ = [
    "Content",
    "Replaceable",
    "umask",
    "missing_folders",
    "check_target",
    "check_targets",
    "write_outputs",
    "sweep_leftovers",
]

#: What an output holds: its bytes, or a callback ``writer(path)`` that creates ``path`` (a file or a folder).
Content = bytes | Callable[[str], None]
#: A check of an existing target a folder output would replace: why it may not be, or None.
Replaceable = Callable[[str], str | None]

#: Suffix of a staged output (a file, or the folder holding a callback's output).
STAGED = ".tmp"
#: Suffix of a target moved aside while its replacement goes in.
BACKUP = ".old"
#: A leftover of a killed run, as :func:`_stage` names it: ``.NAME.XXXXXXXX.tmp`` (a staged file, or the
#: folder of a callback's output) or ``.NAME.XXXXXXXX.old`` (a file target moved aside); the middle part
#: is :mod:`tempfile`'s random name (eight of ``a-z0-9_``).
LEFTOVER = re.compile(r"\.(?P<name>.+)\.[a-z0-9_]{8}(?P<kind>\.tmp|\.old)")


def _process_start() -> float:
    """When this process started (epoch seconds): from Linux /proc, else when this module was imported."""
    try:
        with open("/proc/self/stat", "rb") as f:
            ticks = int(f.read().rsplit(b")", 1)[1].split()[19])  # field 22, starttime
        with open("/proc/stat", "rb") as f:
            boot = next(int(line.split()[1]) for line in f if line.startswith(b"btime "))
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return time.time()


#: Leftovers older than this are a killed run's; newer ones may be a concurrent certgrid's.
STARTED = _process_start()


def umask() -> int:
    """The process's umask (read without changing it for longer than a call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _never(path: str) -> str:
    return "exists, and a folder output replaces nothing that exists: remove it or choose another name"


def missing_folders(path: str) -> list[str]:
    """The folders above ``path`` that do not exist yet, deepest first (:func:`write_outputs` makes them).

    Raises
    ------
    InputError
        A file stands where one of them would go.
    """
    missing, folder = [], os.path.dirname(os.path.abspath(path))
    while not os.path.lexists(folder):
        missing.append(folder)
        folder = os.path.dirname(folder)
    if not os.path.isdir(folder):
        raise InputError(os.path.dirname(path) or ".", f"cannot create the output folder: {folder} is not a folder")
    return missing


def _make_folders(paths: Iterable[str]) -> list[str]:
    """Make the missing folders above ``paths``; those made, deepest first."""
    made: list[str] = []
    for path in paths:
        for folder in reversed(missing_folders(path)):
            try:
                os.mkdir(folder)
            except OSError as err:
                _remove_empty(made)
                raise InputError(
                    os.path.dirname(path) or ".", f"cannot create the output folder ({err.strerror})"
                ) from None
            made.insert(0, folder)
    return made


def _remove_empty(folders: list[str]) -> None:
    for folder in folders:  # deepest first
        _quietly(os.rmdir, folder)


def check_target(
    path: str, *, overwrite: bool, folder: bool | None = False, replaceable: Replaceable | None = None
) -> None:
    """Refuse an output ``path`` that cannot or may not be written.

    Parameters
    ----------
    path : str
        The output.
    overwrite : bool
        Whether an existing output may be replaced.
    folder : bool or None
        The output is a folder (True), a file (False), or not known yet (None:
        only its folder and ``overwrite`` are checked).
    replaceable : callable, optional
        For a folder output: ``replaceable(path)`` is why the existing ``path``
        may not be replaced, or None if it may.  Without it a folder output
        replaces nothing.

    Raises
    ------
    InputError
        The output's folder cannot be made (:func:`missing_folders`), a file
        output is a folder, a folder output may not replace what is there, or
        it exists and ``overwrite`` is False.
    """
    missing_folders(path)
    if folder is False and os.path.isdir(path):
        raise InputError(path, "is a folder; an output must be a file")
    if not os.path.lexists(path):
        return
    if folder:
        why = (replaceable or _never)(path)
        if why:
            raise InputError(path, why)
    if not overwrite:
        raise InputError(path, "already exists (use overwrite to replace it)", params=("overwrite",))
    if not folder and os.path.isfile(path) and not os.stat(path).st_mode & stat.S_IWUSR:
        # a read-only file (a data set's own picture, say) is not an output to replace, even for root
        raise InputError(path, "is read-only; overwrite replaces only files its owner may write (chmod u+w it)")


def check_targets(
    paths: Iterable[str], *, overwrite: bool, folder: bool | None = False, replaceable: Replaceable | None = None
) -> None:
    """:func:`check_target` of every path, in order (the first problem is raised)."""
    for path in paths:
        check_target(path, overwrite=overwrite, folder=folder, replaceable=replaceable)


@dataclass
class _Staged:
    """One output on its way in: the target, where it is staged, where the old target goes."""

    target: str  # as the caller named it (errors name this)
    real: str  # its absolute path ("..", "." or "run/" name the folder itself)
    staged: str
    backup: str
    folder: str | None = None  # the temporary folder holding a callback's output


def write_outputs(
    outputs: Mapping[str, Content] | Iterable[tuple[str, Content]],
    *,
    overwrite: bool,
    replaceable: Replaceable | None = None,
    errors: tuple[type[BaseException], ...] = (OSError,),
) -> None:
    """Write every output, then put them all in place, all or none.

    Parameters
    ----------
    outputs : mapping or iterable of (path, content)
        Each output's path and content: bytes (a file), or a callback
        ``writer(tmp_path)`` that creates ``tmp_path``, a file or a folder,
        inside a temporary folder beside ``path`` (``tmp_path`` has the
        output's own name: a ROS 2 bag names its storage file after its folder).
    overwrite : bool
        Whether existing outputs may be replaced.
    replaceable : callable, optional
        What a folder output may replace (see :func:`check_target`).
    errors : tuple of exception types
        What a failed write raises (``OSError``; a callback's library may add
        its own): these become an :class:`InputError` naming the output.
        Anything else is raised as it is, after the clean-up.

    Raises
    ------
    InputError
        An output may not be written (:func:`check_target`, checked before any
        is staged and again once each is), or writing or renaming one failed:
        ``PATH: cannot write (reason)``.  Nothing was changed: the folders made
        for the outputs (missing ones are) are removed again.
    """
    items = list(outputs.items() if isinstance(outputs, Mapping) else outputs)
    mask = umask()
    staged: list[_Staged] = []
    backups: list[_Staged] = []
    placed: list[_Staged] = []
    made: list[str] = []
    target = items[0][0] if items else "output"
    try:
        for target, content in items:
            check_target(target, overwrite=overwrite, folder=False if isinstance(content, bytes) else None)
        made = _make_folders(path for path, _ in items)
        for parent in dict.fromkeys(os.path.dirname(os.path.abspath(path)) for path, _ in items):
            sweep_leftovers(parent)
        for target, content in items:
            staged.append(_stage(target, content, mask))
        for out in staged:
            target = out.target
            folder = os.path.isdir(out.staged) and not os.path.islink(out.staged)
            check_target(target, overwrite=overwrite, folder=folder, replaceable=replaceable)
        for out in staged:
            target = out.target
            if os.path.lexists(out.real):
                os.replace(out.real, out.backup)
                backups.append(out)
            os.replace(out.staged, out.real)
            placed.append(out)
    except BaseException as err:
        for out in reversed(placed):
            _quietly(_remove, out.real)
        for out in reversed(backups):
            _quietly(os.replace, out.backup, out.real)
        for out in staged:
            _quietly(_remove, out.folder or out.staged)
        _remove_empty(made)
        if isinstance(err, errors):
            raise InputError(target, f"cannot write ({_reason(err)})") from None
        raise
    else:
        for out in backups:
            _quietly(_remove, out.backup)
    finally:
        for out in staged:
            _quietly(_remove, out.folder or out.staged)


def _stage(target: str, content: Content, mask: int) -> _Staged:
    """Write one output beside its target, with the mode it will have there."""
    real = os.path.abspath(target)
    parent, name = os.path.split(real)
    if isinstance(content, bytes):
        mode = stat.S_IMODE(os.stat(real).st_mode) if os.path.exists(real) else 0o666 & ~mask
        fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{name}.", suffix=STAGED)
        out = _Staged(target, real, tmp, tmp[: -len(STAGED)] + BACKUP)
        try:
            os.fchmod(fd, mode)
            with os.fdopen(fd, "wb") as f:
                fd = -1
                f.write(content)
        except BaseException:
            if fd >= 0:
                os.close(fd)
            _quietly(_remove, tmp)
            raise
        return out
    folder = tempfile.mkdtemp(dir=parent, prefix=f".{name}.", suffix=STAGED)
    out = _Staged(target, real, os.path.join(folder, name), os.path.join(folder, BACKUP), folder)
    try:
        content(out.staged)
        if not os.path.lexists(out.staged):
            raise InputError(target, "cannot write (its writer wrote nothing)")
        is_dir = os.path.isdir(out.staged) and not os.path.islink(out.staged)
        same_kind = os.path.exists(real) and os.path.isdir(real) == is_dir
        mode = stat.S_IMODE(os.stat(real).st_mode) if same_kind else (0o777 if is_dir else 0o666) & ~mask
        os.chmod(out.staged, mode)
    except BaseException:
        _quietly(_remove, folder)
        raise
    return out


def sweep_leftovers(folder: str, before: float | None = None) -> list[str]:
    """Remove what a killed run left in ``folder``: staged outputs and targets moved aside.

    Only entries named as :func:`_stage` names them (:data:`LEFTOVER`) and
    last changed before ``before`` are touched, so a concurrent run's staging
    is left alone.  A target moved aside whose target is missing (the run was
    killed between the two renames) is put back rather than removed.

    Parameters
    ----------
    folder : str
        The output folder.
    before : float, optional
        Epoch seconds; :data:`STARTED` (this process's start) by default.

    Returns
    -------
    list of str
        The names removed or put back, sorted.  Failures are ignored (a
        leftover that cannot go stays, as it did).
    """
    before = STARTED if before is None else before
    try:
        names = os.listdir(folder)
    except OSError:
        return []
    swept = []
    for name in sorted(names):
        match = LEFTOVER.fullmatch(name)
        path = os.path.join(folder, name)
        if match is None or not _older(path, before):
            continue
        target = os.path.join(folder, match["name"])
        if match["kind"] == BACKUP:
            moved_aside = path
        else:  # a callback's staging folder holds the target it moved aside as BACKUP
            moved_aside = os.path.join(path, BACKUP) if os.path.isdir(path) else None
        try:
            if moved_aside and os.path.lexists(moved_aside) and not os.path.lexists(target):
                os.replace(moved_aside, target)
            if os.path.lexists(path):
                _remove(path)
        except OSError:
            continue
        swept.append(name)
    return swept


def _older(path: str, before: float) -> bool:
    """Whether ``path`` and everything under it were last changed before ``before`` (symlinks not followed)."""
    try:
        if os.lstat(path).st_mtime >= before:
            return False
        for root, dirs, files in os.walk(path):
            for entry in dirs + files:
                if os.lstat(os.path.join(root, entry)).st_mtime >= before:
                    return False
    except OSError:
        return False
    return True


def _remove(path: str) -> None:
    """Remove a file, a link or a folder with what it holds (gone already is fine)."""
    if os.path.isdir(path) and not os.path.islink(path):
        shutil.rmtree(path)
    elif os.path.lexists(path):
        os.unlink(path)


def _quietly(action, *paths) -> None:
    """Best-effort clean-up: a failure here must not hide the error being reported."""
    try:
        action(*paths)
    except OSError:
        pass


def _reason(err: BaseException) -> str:
    """The first line of what went wrong: an OSError's strerror, else the error's text."""
    text = (err.strerror if isinstance(err, OSError) else None) or str(err).strip() or type(err).__name__
    return text.splitlines()[0]

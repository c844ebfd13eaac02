"""Output paths, checked before a run starts, and written so that nothing is lost at the end.

Every ``--csv``, ``--json``, ``--plot``, ``--truth`` and ``--link`` is checked by the
command line before any work begins: a directory, a place that cannot be written, an image
type matplotlib cannot draw, or a ``--link`` over something that is not an old link of
``balancer simrig`` is a :class:`~balancer_daemon.errors.UsageError` (one line, exit 2).
``-`` means stdout where a stream makes sense (CSV and JSON).

At the end of a run, :func:`write_or_rescue` writes the output; if the path failed after
all (the disk filled, the directory went away), the data goes to a file in the temporary
directory instead and the message says where.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import tempfile
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

from .errors import UsageError

__all__ = ["check_output", "check_link", "check_out_dir", "check_stdout_once", "image_types",
           "write_or_rescue", "write_csv_output", "write_json_output", "STDOUT"]

STDOUT = "-"
#: Where ``balancer simrig`` points its ``--link``: a symlink elsewhere is someone else's.
PTY_DIRS = ("/dev/pts/",)


def image_types() -> tuple[str, ...]:
    """File types the plot backend can write (``png``, ``pdf``, ``svg`` ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(sorted(FigureCanvasBase.get_supported_filetypes()))


def _ancestor(path: Path) -> Path:
    """The nearest existing directory above ``path`` (what must be writable)."""
    parent = path.parent if str(path.parent) else Path(".")
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _check_writable(option: str, path: Path) -> None:
    if path.exists():
        mode = path.stat().st_mode
        if stat.S_ISDIR(mode):
            raise UsageError(f"{option} {path}: is a directory; give a file name in it")
        if not (stat.S_ISREG(mode) or stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)):
            raise UsageError(f"{option} {path}: exists and is not a regular file")
        if not os.access(path, os.W_OK):
            raise UsageError(f"{option} {path}: not writable")
        return
    parent = _ancestor(path)
    if not parent.is_dir():
        raise UsageError(f"{option} {path}: {parent} is not a directory")
    if parent == path.parent:
        _try_create(option, path)
    elif not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: cannot create it, {parent} is not writable")


def _try_create(option: str, path: Path) -> None:
    """Create and remove ``path``: the only test that holds for root and odd file systems."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(path)


def check_output(option: str, value: str | None, *, stdout_ok: bool = True,
                 image: bool = False) -> None:
    """Refuse a bad output path before the run (raises UsageError, one line).

    Parameters
    ----------
    option : str
        The option's name, for the message (``--csv``).
    value : str or None
        What was given; None means the option was not used.
    stdout_ok : bool
        Whether ``-`` (stdout) makes sense for this output.
    image : bool
        The file is a plot: its suffix must be a type the backend draws.
    """
    if value is None:
        return
    if value == STDOUT:
        if stdout_ok:
            return
        raise UsageError(f"{option} -: this output cannot go to stdout; give a file name")
    if not value.strip():
        raise UsageError(f"{option}: empty file name")
    path = Path(value)
    if value.endswith("/") or path.is_dir():
        raise UsageError(f"{option} {value}: is a directory; give a file name in it")
    if image:
        ext = path.suffix.lower().lstrip(".")
        types = image_types()
        if ext not in types:
            what = f"unknown image type '.{ext}'" if ext else "no image type (file suffix)"
            raise UsageError(f"{option} {value}: {what}; use one of {', '.join(types)}")
    _check_writable(option, path)


def check_stdout_once(options: Mapping[str, str | None]) -> bool:
    """At most one output may be stdout; returns whether one is (then text goes to stderr)."""
    on_stdout = [name for name, value in options.items() if value == STDOUT]
    if len(on_stdout) > 1:
        raise UsageError("only one output can go to stdout, got "
                         + " and ".join(f"{name} -" for name in on_stdout))
    return bool(on_stdout)


def check_out_dir(option: str, value: str) -> None:
    """A directory to write into (``demo --out``): existing, or creatable."""
    path = Path(value)
    if path.exists():
        if not path.is_dir():
            raise UsageError(f"{option} {value}: exists and is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise UsageError(f"{option} {value}: not writable")
        return
    parent = _ancestor(path)
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {value}: cannot create it under {parent}")


def check_link(option: str, value: str | None) -> None:
    """``simrig --link PATH``: PATH may be new, or an old symlink of a simrig whose pty is gone;
    anything else (a file, a directory, a link elsewhere, a live pty's link) is refused."""
    if value is None:
        return
    if value == STDOUT or not value.strip():
        raise UsageError(f"{option} {value!r}: give a path for the symlink")
    path = Path(value)
    if path.is_symlink():
        target = os.readlink(path)
        if not target.startswith(PTY_DIRS):
            raise UsageError(f"{option} {value}: is a symlink to {target}, not a link of balancer "
                             "simrig; refusing to replace it")
        if os.path.exists(target):
            raise UsageError(f"{option} {value}: links to {target}, a pty still open (another "
                             "balancer simrig?); refusing to replace it")
        return
    if path.exists():
        kind = "a directory" if path.is_dir() else "a file"
        raise UsageError(f"{option} {value}: exists ({kind}); refusing to replace it")
    parent = _ancestor(path)
    if parent != path.parent:
        raise UsageError(f"{option} {value}: directory {path.parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {value}: cannot create it, {parent} is not writable")


# --------------------------------------------------------------------------- writing


def _rescue_path(what: str) -> Path:
    """A new file in the temporary directory, named after what it holds."""
    name = Path(what)
    fd, path = tempfile.mkstemp(prefix=f"balancer-{name.stem}-", suffix=name.suffix)
    os.close(fd)
    return Path(path)


def write_or_rescue(value: str, what: str, write: Callable[[Path], object],
                    say: Callable[[str], None]) -> Path | None:
    """Write ``what`` with ``write(path)``; on failure write it to a rescue file.

    Returns where it was written (None for stdout or if even the rescue failed); ``say``
    gets one line about a failure.
    """
    if value == STDOUT:
        write_stdout(write, suffix=Path(what).suffix)
        return None
    path = Path(value)
    try:
        write(path)
        return path
    except OSError as exc:
        rescue = _rescue_path(what)
        try:
            write(rescue)
        except OSError as exc2:
            say(f"cannot write {what} to {path} ({exc.strerror or exc}) nor to {rescue} "
                f"({exc2.strerror or exc2}): it is lost")
            return None
        say(f"cannot write {what} to {path} ({exc.strerror or exc}); saved it to {rescue}")
        return rescue


def write_stdout(write: Callable[[Path], object], suffix: str = "") -> None:
    """Run a path writer into a temporary file and copy that to stdout."""
    with tempfile.TemporaryDirectory(prefix="balancer-out-") as tmp:
        path = Path(tmp) / f"out{suffix}"
        write(path)
        sys.stdout.write(path.read_text(encoding="utf-8"))
        sys.stdout.flush()


def write_csv_output(value: str, records: Iterable, say: Callable[[str], None],
                     extra: Sequence[Mapping] | None = None, what: str = "telemetry") -> Path | None:
    """The telemetry CSV at ``value`` (``-``: stdout), never lost to a bad path."""
    from .telemetry import write_csv

    rows = list(records)
    return write_or_rescue(value, f"{what}.csv", lambda p: write_csv(p, rows, extra), say)


def write_json_output(value: str, data: object, say: Callable[[str], None],
                      what: str = "metrics") -> Path | None:
    """A JSON document at ``value`` (``-``: stdout), never lost to a bad path."""
    text = json.dumps(data, indent=2) + "\n"

    def write(path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")

    return write_or_rescue(value, f"{what}.json", write, say)

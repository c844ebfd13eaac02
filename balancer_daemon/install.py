"""``balancer install``: lay out what the rig needs to run the daemon under systemd.

Writes, from the templates shipped in the package (the repository's ``systemd/`` holds the
same files):

* the unit ``/etc/systemd/system/balancer.service``, its ``ExecStart`` pointing at the
  ``balancer`` this command is run from (a venv anywhere works);
* the udev rule ``/etc/udev/rules.d/70-balancer.rules`` (``/dev/balancer``, group,
  FTDI latency timer);
* ``/etc/sysusers.d/balancer.conf`` (the system user, in ``dialout``) and
  ``/etc/tmpfiles.d/balancer.conf`` (its directories);
* ``/etc/balancer/balancer.yaml``, the reference config (or the one ``--config`` names,
  validated first), only if there is none: an edited config is never overwritten.

``--root DIR`` stages everything under ``DIR`` (packagers, tests) and runs nothing;
``--dry-run`` writes nothing and says what it would write.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import stat
import subprocess
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable

from .errors import UsageError

__all__ = ["InstallFile", "plan", "run_install", "exec_command", "template", "UNIT_PATH",
           "CONFIG_PATH", "DEFAULT_USER", "NEXT_COMMANDS"]

UNIT_PATH = "/etc/systemd/system/balancer.service"
UDEV_PATH = "/etc/udev/rules.d/70-balancer.rules"
SYSUSERS_PATH = "/etc/sysusers.d/balancer.conf"
TMPFILES_PATH = "/etc/tmpfiles.d/balancer.conf"
CONFIG_PATH = "/etc/balancer/balancer.yaml"
DEFAULT_USER = "balancer"
#: USB ids of the udev rule's two examples: an Arduino Uno (USB-CDC) and an FTDI FT232R.
USB_IDS = {"ACM_VENDOR": "2341", "ACM_PRODUCT": "0043", "FTDI_VENDOR": "0403",
           "FTDI_PRODUCT": "6001"}
#: What is left to do after the files are in place, in order.
NEXT_COMMANDS = (
    "systemctl daemon-reload",
    "udevadm trigger --subsystem-match=tty --action=add",
    "systemctl enable --now --no-block balancer",
)
_USER_RE = re.compile(r"^[a-z_][a-z0-9_-]{0,30}$")
#: A venv under these is behind ProtectHome=yes: the unit makes them read-only instead.
_HOME_DIRS = ("/home", "/root", "/run/user")


@dataclass(frozen=True)
class InstallFile:
    """One file to lay out: where (absolute, on the target system), what, and how."""

    path: str
    text: str
    mode: int = 0o644
    keep_existing: bool = False  # the config: never replace what the owner edited


def template(name: str) -> str:
    """The text of a template shipped in ``balancer_daemon/data``."""
    return resources.files("balancer_daemon").joinpath("data", name).read_text(encoding="utf-8")


def _fill(text: str, values: dict[str, str]) -> str:
    for key, value in values.items():
        text = text.replace(f"@{key}@", value)
    left = re.findall(r"@[A-Z_]+@", text)
    if left:  # a template and this code disagree: never write a half-filled file
        raise RuntimeError(f"unfilled template placeholders {sorted(set(left))}")
    return text


def exec_command(argv0: str | None = None, python: str | None = None) -> str:
    """How the unit starts the daemon: the ``balancer`` script this runs from, if that is
    what runs, else ``python -m balancer_daemon`` of this interpreter.  Absolute, quoted."""
    argv0 = sys.argv[0] if argv0 is None else argv0
    python = sys.executable if python is None else python
    script = Path(argv0)
    if script.name == "balancer" and script.is_file():
        return _quote(os.path.abspath(script))
    return f"{_quote(os.path.abspath(python))} -m balancer_daemon"


def _quote(path: str) -> str:
    # systemd splits ExecStart= like a shell, with the same double quotes
    return f'"{path}"' if re.search(r"\s", path) else path


def _exec_path(exec_cmd: str) -> str:
    return shlex.split(exec_cmd)[0]


def plan(user: str = DEFAULT_USER, exec_cmd: str | None = None,
         config_text: str | None = None) -> list[InstallFile]:
    """The files of an installation for ``user``, the unit starting ``exec_cmd``; the config
    is ``config_text`` (default: the packaged reference config)."""
    if not _USER_RE.match(user):
        raise UsageError(f"--user {user!r}: not a valid system user name "
                         "(lower case letters, digits, '_' and '-', at most 31)")
    exec_cmd = exec_cmd or exec_command()
    under_home = any(_exec_path(exec_cmd).startswith(d + "/") for d in _HOME_DIRS)
    values = {"EXEC": exec_cmd, "USER": user, **USB_IDS,
              "PROTECT_HOME": "read-only" if under_home else "yes"}
    return [
        InstallFile(UNIT_PATH, _fill(template("balancer.service"), values)),
        InstallFile(UDEV_PATH, _fill(template("70-balancer.rules"), values)),
        InstallFile(SYSUSERS_PATH, _fill(template("balancer.sysusers"), values)),
        InstallFile(TMPFILES_PATH, _fill(template("balancer.tmpfiles"), values)),
        InstallFile(CONFIG_PATH, template("balancer.yaml") if config_text is None else config_text,
                    mode=0o644, keep_existing=True),
    ]


def _staged(root: Path, path: str) -> Path:
    return root / path.lstrip("/")


def _unreadable_dirs(path: str) -> list[str]:
    """Directories above ``path`` that a user other than their owner and group cannot enter
    (the daemon's user could not start the venv there)."""
    out = []
    for parent in Path(path).parents:
        try:
            if not os.stat(parent).st_mode & stat.S_IXOTH:
                out.append(str(parent))
        except OSError:
            break
    return out


def run_install(root: str | None = None, user: str = DEFAULT_USER, dry_run: bool = False,
                exec_cmd: str | None = None, out: Callable[[str], None] = print,
                runner: Callable[[list[str]], int] | None = None,
                config_text: str | None = None) -> int:
    """Write the files (under ``root`` if given); print each path and what is left to do.

    Returns the exit status.  ``runner`` runs the set-up commands of a real installation
    (``systemd-sysusers``, ``systemd-tmpfiles``); injected by tests.  ``config_text``: the
    config to install (default: the packaged reference config).
    """
    files = plan(user, exec_cmd, config_text)
    base = Path(root) if root else Path("/")
    verb = "would write" if dry_run else "wrote"
    for f in files:
        target = _staged(base, f.path)
        if f.keep_existing and (target.exists() or target.is_symlink()):
            out(f"kept {target} (exists; never overwritten)")
            continue
        if not dry_run:
            _write(target, f)
        out(f"{verb} {target}")
    exec_path = _exec_path(exec_cmd or exec_command())
    blocked = _unreadable_dirs(exec_path)
    if blocked:
        out(f"warning: user {user} cannot reach {exec_path}: {', '.join(blocked)} not "
            "searchable by others; put the venv under /opt or /srv")
    setup = [["systemd-sysusers", SYSUSERS_PATH], ["systemd-tmpfiles", "--create", TMPFILES_PATH]]
    if root or dry_run:
        todo = [shlex.join(c) for c in setup]
    else:
        todo = [shlex.join(c) for c in setup if not _run_setup(c, out, runner)]
    todo += list(NEXT_COMMANDS)
    out("then run" + (" on the rig" if root else "") + ":")
    for cmd in todo:
        out(f"  sudo {cmd}")
    return 0


def _write(target: Path, f: InstallFile) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".balancer-tmp")
        tmp.write_text(f.text, encoding="utf-8")
        os.chmod(tmp, f.mode)
        os.replace(tmp, target)
    except PermissionError:
        raise UsageError(f"cannot write {target}: permission denied (run it with sudo, or "
                         "stage the files with --root DIR)") from None
    except OSError as exc:
        raise UsageError(f"cannot write {target}: {exc.strerror or exc}") from None


def _run_setup(cmd: list[str], out: Callable[[str], None],
               runner: Callable[[list[str]], int] | None) -> bool:
    """Run a set-up command of a real installation; False if it is left to the owner."""
    if runner is None:
        if shutil.which(cmd[0]) is None:
            return False
        runner = lambda c: subprocess.run(c, check=False).returncode  # noqa: E731
    code = runner(cmd)
    out(f"ran {shlex.join(cmd)}" + ("" if code == 0 else f" (exit status {code})"))
    return code == 0


def run_install_command(args) -> int:
    """``balancer install [--config FILE] [--root DIR] [--user NAME] [--dry-run]``: with
    ``--config``, that file (once it validates) is the config installed, not the reference."""
    text = None
    if getattr(args, "config", None):
        from .config import load_config

        load_config(args.config)  # a config that does not validate is refused (exit 2)
        text = Path(args.config).read_text(encoding="utf-8")
    return run_install(root=args.root, user=args.user, dry_run=args.dry_run, config_text=text)

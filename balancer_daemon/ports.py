"""What is wrong with a serial port, said once and exactly, before the loop starts.

:func:`probe` opens the port the way the link does and turns every failure into a
:class:`PortFault` with one line of text and whether waiting can help:

=================  =======  ===============================================================
fault              retry    why
=================  =======  ===============================================================
``missing``        yes      no such device: the rig may be unplugged (udev makes
                            ``/dev/balancer`` when it comes)
``permission``     yes      the daemon's user is not in the device's group (a udev rule or
                            a group change fixes it while we wait)
``not_a_tty``      no       a directory, a regular file, a character device that is no tty
``locked``         no       another process holds the port (``exclusive=True``: flock)
``bad_url``        no       not a pyserial URL
``error``          yes      anything else the OS says (EIO while a device settles ...)
=================  =======  ===============================================================
"""

from __future__ import annotations

import errno as E
import grp
import os
import stat
from collections.abc import Callable
from typing import Any

import serial

__all__ = ["PortFault", "probe", "UDEV_RULE"]

#: Where ``balancer install`` puts the rule that names the rig and sets its group.
UDEV_RULE = "/etc/udev/rules.d/70-balancer.rules"


class PortFault(Exception):
    """A port that cannot be used: ``kind`` (see the module table), ``retry``, one line."""

    def __init__(self, kind: str, message: str, retry: bool):
        self.kind = kind
        self.retry = retry
        super().__init__(message)


def _group(gid: int) -> str:
    try:
        return grp.getgrgid(gid).gr_name
    except KeyError:
        return str(gid)


def _kind_of(mode: int) -> str | None:
    """What a non-device is, or None for a character device."""
    if stat.S_ISCHR(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISREG(mode):
        return "a regular file"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a character device"


def _missing(url: str) -> PortFault:
    return PortFault("missing", f"no such device {url}: is the rig plugged in? (udev names it "
                     f"/dev/balancer with the rule {UDEV_RULE}); waiting for it", retry=True)


def _permission(url: str, gid: int | None) -> PortFault:
    group = _group(gid) if gid is not None else "dialout"
    return PortFault("permission", f"permission denied on {url}: the daemon's user must be in "
                     f"group '{group}' (the device's group; `balancer install` adds its user to "
                     f"dialout and writes the udev rule {UDEV_RULE} that gives the rig that "
                     "group); waiting for it", retry=True)


def _stat(url: str) -> os.stat_result:
    try:
        return os.stat(url)  # follows /dev/balancer to the tty
    except FileNotFoundError:
        raise _missing(url) from None
    except PermissionError:
        raise _permission(url, None) from None
    except OSError as exc:
        raise PortFault("error", f"cannot reach {url}: {exc.strerror or exc}; retrying",
                        retry=True) from None


def probe(url: str, baudrate: int, opener: Callable[[str, int], Any]):
    """Open ``url`` with ``opener`` (the link's); return the open port.

    Raises
    ------
    PortFault
        What is wrong, and whether a retry can help.
    """
    st = None
    if "://" not in url:  # a device path (loop://, spy://, socket:// are pyserial's own)
        st = _stat(url)
        what = _kind_of(st.st_mode)
        if what is not None:
            raise PortFault("not_a_tty", f"{url} is {what}, not a serial device", retry=False)
    try:
        return opener(url, baudrate)
    except ValueError as exc:  # pyserial: "invalid URL, protocol 'x' not known"
        raise PortFault("bad_url", f"{url}: {exc}", retry=False) from None
    except (serial.SerialException, OSError) as exc:
        raise _classify(url, exc, st) from None


def _classify(url: str, exc: BaseException, st: os.stat_result | None) -> PortFault:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if "exclusively lock" in text or code in (E.EWOULDBLOCK, E.EAGAIN):
        return PortFault("locked", f"another balancer holds {url}", retry=False)
    if code == E.EBUSY:
        return PortFault("locked", f"another process holds {url} (device busy)", retry=False)
    if code in (E.EACCES, E.EPERM):
        return _permission(url, st.st_gid if st is not None else None)
    if code in (E.ENOENT, E.ENODEV, E.ENXIO):
        return _missing(url)
    if code == E.ENOTTY or "Could not configure port" in text:
        return PortFault("not_a_tty", f"{url} is not a tty (a serial device has terminal "
                         "settings; this one has none)", retry=False)
    return PortFault("error", f"cannot open {url}: {text}; retrying", retry=True)

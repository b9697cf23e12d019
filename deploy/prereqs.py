"""What a robot laptop needs besides this package, checked on the laptop itself (`deploy check
--laptop`, or on every laptop over ssh with `deploy check INVENTORY --laptops`).

- A C compiler and the Python headers: the agent compiles its numeric kernels ahead of time with
  numba.pycc (swarm/kernels.py) on its first start; without them it falls back to the JIT, which
  compiles in every process and is slower to start.
- Read and write access to the Kobuki's serial device for the service user: membership of the
  device's group (``dialout`` on Ubuntu and Debian).
"""

from __future__ import annotations

import grp
import os
import pwd
import shlex
import shutil
import stat
import sysconfig
from dataclasses import dataclass
from pathlib import Path

SERIAL_GROUP = "dialout"


@dataclass(frozen=True)
class Check:
    """The outcome of one prerequisite: ``fix`` says what to install or change when not ``ok``."""

    name: str
    ok: bool
    detail: str
    fix: str = ""

    def line(self) -> str:
        mark = "ok  " if self.ok else "FAIL"
        tail = "" if self.ok or not self.fix else f"  -> {self.fix}"
        return f"  [{mark}] {self.name}: {self.detail}{tail}"


def check_compiler() -> Check:
    """The C compiler Python's build configuration names (``CC``, as numba.pycc calls it)."""
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    words = shlex.split(cc)
    exe = shutil.which(words[0]) if words else None
    if exe:
        return Check("C compiler", True, f"{words[0]} ({exe})")
    return Check("C compiler", False, f"{cc!r} not found on the PATH",
                 "sudo apt install build-essential")


def check_python_headers() -> Check:
    """``Python.h`` of the running interpreter (the ahead-of-time kernels are a C extension)."""
    include = Path(sysconfig.get_paths()["include"])
    header = include / "Python.h"
    if header.is_file():
        return Check("Python headers", True, str(header))
    ver = sysconfig.get_python_version()
    return Check("Python headers", False, f"no {header}", f"sudo apt install python{ver}-dev")


def _user_groups(user: str) -> set[str] | None:
    try:
        pw = pwd.getpwnam(user)
    except KeyError:
        return None
    names = {g.gr_name for g in grp.getgrall() if user in g.gr_mem}
    try:
        names.add(grp.getgrgid(pw.pw_gid).gr_name)
    except KeyError:
        pass
    return names


def check_serial(device: str, user: str) -> Check:
    """``user`` may read and write ``device``: it is the owner, or in the device's group (or, while
    the device is unplugged, in ``dialout``, the group udev gives USB serial adapters)."""
    name = f"serial access of {user} to {device}"
    groups = _user_groups(user)
    if groups is None:
        return Check(name, False, f"no user {user!r}", f"sudo useradd -m -G {SERIAL_GROUP} {user}")
    try:
        st = os.stat(device)
    except FileNotFoundError:
        if SERIAL_GROUP in groups:
            return Check(name, True, f"{device} not plugged in; {user} is in {SERIAL_GROUP}")
        return Check(name, False, f"{device} not plugged in and {user} is not in {SERIAL_GROUP}",
                     f"sudo usermod -aG {SERIAL_GROUP} {user}")
    except OSError as exc:
        return Check(name, False, f"cannot stat {device}: {exc.strerror}")
    try:
        owner = pwd.getpwuid(st.st_uid).pw_name
    except KeyError:
        owner = str(st.st_uid)
    try:
        group = grp.getgrgid(st.st_gid).gr_name
    except KeyError:
        group = str(st.st_gid)
    mode = stat.S_IMODE(st.st_mode)
    rw = stat.S_IRUSR | stat.S_IWUSR
    if user == "root" or (owner == user and mode & rw == rw):
        return Check(name, True, f"{user} owns {device}")
    if group in groups and mode & (stat.S_IRGRP | stat.S_IWGRP) == stat.S_IRGRP | stat.S_IWGRP:
        return Check(name, True, f"{user} is in {group}, which may read and write {device}")
    if mode & (stat.S_IROTH | stat.S_IWOTH) == stat.S_IROTH | stat.S_IWOTH:
        return Check(name, True, f"{device} is world read-write")
    return Check(name, False, f"{device} is {owner}:{group} mode {mode:o}; {user} is not in {group}",
                 f"sudo usermod -aG {group} {user} (then log in again)")


def laptop_checks(device: str | None, user: str) -> list[Check]:
    """Every prerequisite of a robot laptop; ``device`` None skips the serial check (ROS 2 robots,
    whose kobuki_ros node owns the port)."""
    checks = [check_compiler(), check_python_headers()]
    if device is not None:
        checks.append(check_serial(device, user))
    return checks

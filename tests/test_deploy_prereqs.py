"""`deploy check --laptop` finds what the ahead-of-time kernel build and the Kobuki's serial port
need on a robot laptop (deploy/prereqs.py), and `deploy check INVENTORY --laptops` runs it on
every laptop."""

from __future__ import annotations

import getpass
import os
import sysconfig

from deploy import prereqs
from deploy.cli import main as deploy_main

EXAMPLE = "deploy/examples/inventory.toml"


def test_compiler_found_and_missing(monkeypatch):
    monkeypatch.setenv("CC", "sh -c")
    assert prereqs.check_compiler().ok
    monkeypatch.setenv("CC", "/nonexistent/cc-of-nobody -O2")
    c = prereqs.check_compiler()
    assert not c.ok and "build-essential" in c.fix


def test_python_headers_found_and_missing(monkeypatch, tmp_path):
    real = sysconfig.get_paths

    def paths(include):
        return lambda *a, **k: {**real(*a, **k), "include": str(include)}

    monkeypatch.setattr(sysconfig, "get_paths", paths(tmp_path))
    c = prereqs.check_python_headers()
    assert not c.ok and c.fix.startswith("sudo apt install python3")
    (tmp_path / "Python.h").write_text("/* */\n")
    assert prereqs.check_python_headers().ok


def test_serial_access(monkeypatch, tmp_path):
    me = getpass.getuser()
    dev = tmp_path / "ttyUSB0"
    dev.write_bytes(b"")
    os.chmod(dev, 0o600)
    assert prereqs.check_serial(str(dev), me).ok  # the owner (or root)
    assert not prereqs.check_serial(str(dev), "no-such-user-xyz").ok
    # a user who is neither owner nor in the device's group
    monkeypatch.setattr(prereqs, "_user_groups", lambda user: {"users"})
    c = prereqs.check_serial(str(dev), "nobody")
    assert not c.ok and "usermod -aG" in c.fix
    os.chmod(dev, 0o666)
    assert prereqs.check_serial(str(dev), "nobody").ok
    # unplugged: membership of dialout is what counts
    gone = str(tmp_path / "absent")
    assert not prereqs.check_serial(gone, "nobody").ok
    monkeypatch.setattr(prereqs, "_user_groups", lambda user: {"users", "dialout"})
    assert prereqs.check_serial(gone, "nobody").ok


def test_check_laptop_exit_status_and_output(monkeypatch, tmp_path, capsys):
    dev = tmp_path / "kobuki"
    dev.write_bytes(b"")
    monkeypatch.setenv("CC", "sh")
    assert deploy_main(["check", "--laptop", "--device", str(dev)]) == 0
    assert "all met" in capsys.readouterr().out
    monkeypatch.setenv("CC", "/nonexistent/gcc")
    assert deploy_main(["check", "--laptop"]) == 1
    out = capsys.readouterr().out
    assert "[FAIL] C compiler" in out and "missing C compiler" in out
    assert deploy_main(["check"]) == 2  # neither an inventory nor --laptop


def test_check_laptops_over_ssh_dry_run(capsys):
    assert deploy_main(["check", EXAMPLE, "--laptops", "--dry-run"]) == 0
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("ssh ")]
    assert len(lines) == 5
    assert "tb1.lab '/opt/swarm/venv/bin/deploy check --laptop --user turtlebot --device " \
           "/dev/kobuki'" in lines[0]
    assert "tb5.lab" in lines[4] and "--device" not in lines[4]  # the ROS 2 robot: no serial

"""``balancer install --root DIR``: every file laid out, the unit hardened, an edited config kept;
the wheel carries the config and the protocol, and runs from any directory."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

from balancer_daemon import cli
from balancer_daemon.install import plan, run_install

REPO = Path(__file__).resolve().parents[1]
FILES = ("etc/systemd/system/balancer.service", "etc/udev/rules.d/70-balancer.rules",
         "etc/sysusers.d/balancer.conf", "etc/tmpfiles.d/balancer.conf",
         "etc/balancer/balancer.yaml")
MAX_EXPOSURE = 1.0


def _stage(tmp_path, capsys, *extra):
    root = tmp_path / "root"
    assert cli.main(["install", "--root", str(root), *extra]) == 0
    return root, capsys.readouterr().out


def test_staged_install_lays_out_every_file(tmp_path, capsys):
    root, out = _stage(tmp_path, capsys, "--user", "rig")
    for rel in FILES:
        assert (root / rel).is_file(), rel
        assert f"wrote {root / rel}" in out
    for cmd in ("systemctl daemon-reload", "udevadm trigger", "systemctl enable --now --no-block balancer"):
        assert cmd in out
    unit = (root / FILES[0]).read_text()
    exec_start = re.search(r"^ExecStart=(.*)$", unit, re.M).group(1)
    assert exec_start == f"{sys.executable} -m balancer_daemon run --config /etc/balancer/balancer.yaml"
    assert "User=rig" in unit and "SupplementaryGroups=dialout" in unit
    for line in ("Type=notify", "Restart=on-failure", "RestartPreventExitStatus=2",
                 "RuntimeDirectory=balancer", "CPUSchedulingPolicy=fifo"):
        assert line in unit.splitlines()
    assert re.search(r"^WatchdogSec=\d+$", unit, re.M)
    assert not re.search(r"@[A-Z_]+@", unit)            # every placeholder filled
    sysusers = (root / FILES[2]).read_text()
    assert re.search(r"^u rig ", sysusers, re.M) and re.search(r"^m rig dialout$", sysusers, re.M)
    rules = (root / FILES[1]).read_text()
    assert 'SYMLINK+="balancer"' in rules and 'ATTR{latency_timer}="1"' in rules
    assert "udevadm info" in rules
    cfg = (root / FILES[4]).read_text()
    assert "url: /dev/balancer" in cfg
    assert cli.main(["model", "--config", str(root / FILES[4])]) == 0


def test_an_edited_config_is_never_overwritten(tmp_path, capsys):
    root, _ = _stage(tmp_path, capsys)
    config = root / FILES[4]
    config.write_text(config.read_text().replace("kp: 25.6", "kp: 33.0"))
    unit = root / FILES[0]
    unit.write_text("stale\n")
    root, out = _stage(tmp_path, capsys)
    assert "kp: 33.0" in config.read_text()
    assert f"kept {config}" in out
    assert unit.read_text() != "stale\n"                # ours: brought up to date


def test_dry_run_writes_nothing(tmp_path, capsys):
    root, out = _stage(tmp_path, capsys, "--dry-run")
    assert not root.exists()
    assert out.count("would write") == len(FILES)


def test_a_bad_user_name_is_a_usage_error(tmp_path, capsys):
    assert cli.main(["install", "--root", str(tmp_path), "--user", "Bad User"]) == 2
    assert "not a valid system user name" in capsys.readouterr().err


def test_exec_start_is_the_balancer_it_runs_from_and_home_is_read_only(tmp_path):
    script = tmp_path / "home" / "bin" / "balancer"
    files = plan("balancer", exec_cmd="/home/u/venv/bin/balancer")
    unit = files[0].text
    assert "ExecStart=/home/u/venv/bin/balancer run --config" in unit
    assert "ProtectHome=read-only" in unit                # a venv in a home must stay readable
    script.parent.mkdir(parents=True)
    script.write_text("#!/bin/sh\n")
    from balancer_daemon.install import exec_command

    assert exec_command(argv0=str(script)) == str(script)
    assert exec_command(argv0="/usr/bin/pytest", python="/opt/v/bin/python") == \
        "/opt/v/bin/python -m balancer_daemon"


def test_a_real_install_runs_sysusers_and_tmpfiles(tmp_path, monkeypatch):
    """Without --root the set-up commands run (here through an injected runner, with the
    files redirected into tmp_path so nothing touches this machine's /etc)."""
    import balancer_daemon.install as inst

    monkeypatch.setattr(inst, "_staged", lambda base, path: tmp_path / path.lstrip("/"))
    ran, out = [], []
    assert run_install(root=None, runner=lambda cmd: ran.append(cmd) or 0, out=out.append) == 0
    assert ran == [["systemd-sysusers", "/etc/sysusers.d/balancer.conf"],
                   ["systemd-tmpfiles", "--create", "/etc/tmpfiles.d/balancer.conf"]]
    todo = out[out.index("then run:") + 1:]
    assert [t.strip() for t in todo] == ["sudo systemctl daemon-reload",
                                         "sudo udevadm trigger --subsystem-match=tty --action=add",
                                         "sudo systemctl enable --now --no-block balancer"]


def _exposure(unit: Path) -> float:
    proc = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)],
                          capture_output=True, text=True, timeout=120)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", proc.stdout + proc.stderr)
    assert m, proc.stdout + proc.stderr
    return float(m.group(1))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze not installed (.ci/run installs Debian's systemd)")
def test_the_installed_unit_scores_at_most_1_0_and_verifies(tmp_path, capsys):
    root, _ = _stage(tmp_path, capsys)
    unit = root / FILES[0]
    assert _exposure(unit) <= MAX_EXPOSURE
    home = tmp_path / "home" / "balancer.service"           # a venv in a home: ProtectHome=read-only
    home.parent.mkdir()
    home.write_text(plan("balancer", exec_cmd="/home/u/venv/bin/balancer")[0].text)
    assert _exposure(home) <= MAX_EXPOSURE
    text = unit.read_text()
    # the hardening must not silently drop the real-time policy
    assert "RestrictRealtime=no" in text and "LimitRTPRIO=" in text
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr   # ExecStart exists, keys known


def test_the_repository_template_is_the_packaged_one():
    from balancer_daemon.install import template

    for name in ("balancer.service", "70-balancer.rules", "balancer.sysusers", "balancer.tmpfiles"):
        assert template(name) == (REPO / "systemd" / name).read_text()
    assert template("balancer.yaml") == (REPO / "config" / "balancer.yaml").read_text()


# --------------------------------------------------------------------------- the wheel


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(out), str(REPO)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    (whl,) = out.glob("balancer-*.whl")
    return whl


def test_the_wheel_carries_config_protocol_templates_and_licence(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for need in ("balancer_daemon/data/balancer.yaml", "balancer_daemon/data/balancer.service",
                 "balancer_daemon/data/70-balancer.rules", "balancer_daemon/py.typed",
                 "firmware_protocol/PROTOCOL.md", "firmware_protocol/vectors.json",
                 # the firmware's sources, which --firmware native|avr compiles
                 "firmware_protocol/c/bal_fw.c", "firmware_protocol/c/bal_wire.h",
                 "firmware_protocol/arduino/main.c", "firmware_protocol/arduino/simavr/avr_rig.c"):
        assert need in names, need
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in names)
    text = zipfile.ZipFile(wheel).read("balancer_daemon/data/balancer.yaml").decode()
    assert text == (REPO / "config" / "balancer.yaml").read_text()   # a copy, not a symlink


def test_the_wheel_in_a_fresh_venv_runs_model_from_any_directory(wheel, tmp_path):
    """A fresh venv (its dependencies borrowed from this one, so no network), the wheel
    installed into it, ``balancer model`` run from a directory with no config anywhere."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                          capture_output=True, text=True, check=True).stdout.strip()
    ours = [p for p in sys.path if p.endswith("site-packages")]
    # the deps only: this venv's site-packages as a plain path (its editable hook not run)
    Path(site, "deps.pth").write_text("\n".join(ours) + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q",
                           "--no-deps", "--no-index", str(wheel)], capture_output=True, text=True,
                          timeout=300)
    if proc.returncode and "no such option: --python" in proc.stderr:
        pytest.skip("pip too old for --python")
    assert proc.returncode == 0, proc.stderr
    anywhere = tmp_path / "elsewhere"
    anywhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("BALANCER_CONFIG", "PYTHONPATH")}
    if Path("/etc/balancer/balancer.yaml").exists():
        pytest.skip("this machine has /etc/balancer/balancer.yaml: the fallback cannot show")
    run = subprocess.run([str(env_dir / "bin" / "balancer"), "model"], cwd=anywhere, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    first = run.stdout.splitlines()[0]
    assert str(Path(site) / "balancer_daemon" / "data" / "balancer.yaml") in first
    assert "packaged reference" in first
    where = subprocess.run([str(py), "-c", "import balancer_daemon; print(balancer_daemon.__file__)"],
                           cwd=anywhere, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.startswith(site)                  # the wheel, not the source tree
    version = subprocess.run([str(py), "-m", "balancer_daemon", "--version"], cwd=anywhere,
                             env=env, capture_output=True, text=True)
    assert version.stdout.strip().startswith("balancer ")


def test_a_venv_the_daemon_user_cannot_reach_is_warned_about(tmp_path):
    private = tmp_path / "private"
    (private / "bin").mkdir(parents=True)
    private.chmod(0o700)
    out = []
    run_install(root=str(tmp_path / "root"), exec_cmd=str(private / "bin" / "balancer"),
                out=out.append)
    warn = [line for line in out if line.startswith("warning:")]
    assert len(warn) == 1 and str(private) in warn[0] and "/opt" in warn[0]
    from balancer_daemon.install import _unreadable_dirs

    assert str(private) in _unreadable_dirs(str(private / "bin" / "balancer"))
    private.chmod(0o755)
    assert str(private) not in _unreadable_dirs(str(private / "bin" / "balancer"))


def test_the_installed_unit_lets_tune_save_replace_the_config(tmp_path):
    """`balancer tune save` writes a temporary file beside /etc/balancer/balancer.yaml and
    renames it: under ProtectSystem=strict the unit must open that one directory for writing,
    and tmpfiles must give it to the daemon's group."""
    from balancer_daemon.install import run_install

    run_install(root=str(tmp_path), user="balancer", exec_cmd="/opt/b/bin/balancer",
                out=lambda line: None)
    unit = (tmp_path / "etc/systemd/system/balancer.service").read_text()
    tmpfiles = (tmp_path / "etc/tmpfiles.d/balancer.conf").read_text()
    assert "ProtectSystem=strict" in unit
    assert "ReadWritePaths=/etc/balancer\n" in unit
    assert "d /etc/balancer 2775 root balancer -" in tmpfiles


def test_install_with_config_installs_that_config_once_it_validates(tmp_path, capsys,
                                                                    reference_config_path):
    mine = tmp_path / "mine.yaml"
    mine.write_text(reference_config_path.read_text().replace("kp: 25.6", "kp: 45.0", 1))
    assert "kp: 45.0" in mine.read_text()
    root, _ = _stage(tmp_path, capsys, "--config", str(mine))
    assert (root / FILES[4]).read_text() == mine.read_text()
    broken = tmp_path / "broken.yaml"
    broken.write_text(mine.read_text().replace("kp: 45.0", "kpp: 45.0", 1))
    other = tmp_path / "other"
    assert cli.main(["--config", str(broken), "install", "--root", str(other)]) == 2
    assert "unknown key" in capsys.readouterr().err
    assert not other.exists()                       # nothing laid out from a broken config


def test_an_unplugged_rig_does_not_hold_up_the_boot(tmp_path):
    """READY=1 waits for the first handshake; a target waits for the units it wants unless they
    drop the default dependencies, so the unit must, and keep the shutdown ordering itself."""
    from balancer_daemon.install import NEXT_COMMANDS, run_install

    run_install(root=str(tmp_path), user="balancer", exec_cmd="/opt/b/bin/balancer",
                out=lambda line: None)
    unit = (tmp_path / "etc/systemd/system/balancer.service").read_text()
    for line in ("Type=notify", "DefaultDependencies=no", "Conflicts=shutdown.target",
                 "Before=shutdown.target", "After=sysinit.target basic.target",
                 "WantedBy=multi-user.target"):
        assert line + "\n" in unit
    assert "systemctl enable --now --no-block balancer" in NEXT_COMMANDS

"""Output paths: refused before the run (exit 2, one line), '-' is stdout, nothing lost at the end."""

from __future__ import annotations

import csv
import io
import json
import os
import sys
from pathlib import Path

import pytest

from balancer_daemon import cli
from balancer_daemon.errors import UsageError
from balancer_daemon.outputs import (check_link, check_output, write_csv_output,
                                     write_json_output)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _not_under_systemd(monkeypatch):
    """These tests set the systemd environment themselves where they need it."""
    for name in ("INVOCATION_ID", "JOURNAL_STREAM", "NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        monkeypatch.delenv(name, raising=False)


def _refused(argv, capsys, needle):
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err


@pytest.mark.parametrize("argv_tail, needle", [
    (["run", "--csv", "{d}"], "is a directory"),
    (["run", "--csv", "{d}/"], "is a directory"),
    (["sim", "--json", "{d}"], "is a directory"),
    (["sim", "--csv", "/sys/balancer-test.csv"], "cannot write there"),
    (["sim", "--csv", "{f}/x.csv"], "is not a directory"),
    (["sim", "--plot", "{d}/run.xyz"], "unknown image type '.xyz'"),
    (["sim", "--plot", "{d}/run"], "no image type"),
    (["sim", "--plot", "-"], "cannot go to stdout"),
    (["sim", "--json", "-", "--csv", "-"], "only one output can go to stdout, got --json - and --csv -"),
    (["simrig", "--truth", "{d}"], "is a directory"),
    (["simrig", "--truth", "-"], "cannot go to stdout"),
    (["simrig", "--link", "{f}"], "refusing to replace it"),
    (["simrig", "--link", "{d}"], "refusing to replace it"),
    (["simrig", "--link", "{elsewhere}"], "not a link of balancer simrig"),
    (["demo", "--out", "{f}"], "not a directory"),
])
def test_bad_output_paths_are_refused_before_the_run(argv_tail, needle, tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("precious\n")
    elsewhere = tmp_path / "link"
    elsewhere.symlink_to(f)
    argv = [a.format(d=tmp_path, f=f, elsewhere=elsewhere) for a in argv_tail]
    if argv[0] == "run":
        argv += ["--port", str(tmp_path / "no-such-rig"), "--duration", "60"]  # would wait 60 s
    _refused(argv, capsys, needle)
    assert f.read_text() == "precious\n" and elsewhere.is_symlink()


def test_link_over_a_live_pty_is_refused_and_a_stale_one_replaced(tmp_path):
    master, slave = os.openpty()
    try:
        live = tmp_path / "live"
        live.symlink_to(os.ttyname(slave))
        with pytest.raises(UsageError, match="a pty still open"):
            check_link("--link", str(live))
    finally:
        os.close(master)
        os.close(slave)
    stale = tmp_path / "stale"
    stale.symlink_to("/dev/pts/999999")
    check_link("--link", str(stale))                   # an old link of a simrig: fine
    check_link("--link", str(tmp_path / "new"))
    with pytest.raises(UsageError, match="does not exist"):
        check_link("--link", str(tmp_path / "no" / "dir"))


def test_simrig_removes_only_its_own_link(tmp_path):
    """At exit the simrig removes its link, never what was put there meanwhile."""
    import signal
    import subprocess
    import time

    def run(replace_with_file: bool) -> Path:
        link = tmp_path / f"rig-{replace_with_file}"
        proc = subprocess.Popen([sys.executable, "-m", "balancer_daemon", "simrig", "--link",
                                 str(link), "--duration", "30"], cwd=REPO,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            for _ in range(1500):
                if link.is_symlink():
                    break
                time.sleep(0.01)
            assert link.is_symlink() and os.readlink(link).startswith("/dev/pts/")
            if replace_with_file:
                link.unlink()
                link.write_text("mine\n")
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        return link

    assert not run(False).is_symlink()
    assert run(True).read_text() == "mine\n"


def test_csv_to_stdout_in_sim(capsys):
    code = cli.main(["sim", "--scenario", "hold", "--duration", "0.2", "--csv", "-"])
    out, err = capsys.readouterr()
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == 40 and "x_true" in rows[0]
    assert "scenario hold" in err                       # the summary stays off stdout
    assert not Path("-").exists()


def test_checks_accept_good_paths(tmp_path):
    check_output("--csv", str(tmp_path / "new" / "t.csv"))  # created at the end
    check_output("--csv", "-")
    check_output("--csv", "/dev/null")
    check_output("--plot", str(tmp_path / "p.svg"), stdout_ok=False, image=True)
    check_output("--csv", None)
    assert not (tmp_path / "new").exists()              # checking creates nothing


def test_telemetry_is_rescued_when_the_path_fails_at_the_end(tmp_path, monkeypatch):
    monkeypatch.setenv("TMPDIR", str(tmp_path / "rescue"))
    (tmp_path / "rescue").mkdir()
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)       # re-read TMPDIR
    gone = tmp_path / "gone"
    gone.write_text("")                                  # a file where the directory was
    said = []
    rows = [{"t": 0.0, "x": 1.0}, {"t": 0.005, "x": 2.0}]
    where = write_csv_output(str(gone / "t.csv"), rows, said.append)
    assert where is not None and where.parent == tmp_path / "rescue"
    assert list(csv.DictReader(where.open())) == [{"t": "0.0", "x": "1.0"}, {"t": "0.005", "x": "2.0"}]
    assert len(said) == 1 and str(where) in said[0] and str(gone / "t.csv") in said[0]
    where = write_json_output(str(gone / "m.json"), {"a": 1}, said.append)
    assert json.loads(where.read_text()) == {"a": 1}

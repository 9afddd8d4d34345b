"""Ending a run ends its workers: SIGTERM and SIGHUP end a run as Ctrl-C does, and after
SIGKILL of the parent no worker and no compiler of the run is left (issue 27).

Every command that starts processes runs in its own process group (a new session); the
test ends the parent once its workers run and then looks at the whole group."""

import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.slow

#: The commands that start worker processes, each sized to run for much longer than the
#: test waits.
COMMANDS = {
    "region": ["region", "--vx", *[str(v) for v in range(30, 51)], "--workers", "2"],
    "sweep": ["sweep", "--grid", "mu=0.8,0.9,1.0", "--grid", "beta=0.6,0.7", "--vx", "30",
              "40", "50", "--workers", "2"],
    "mpc": ["mpc", "--scenario", "all", "--vx", "40", "--no-plot", "--workers", "2"],
    "verify": ["verify", "--vx", "30", "--grid", "40x40", "--no-plot", "--workers", "2"],
    "paper": ["paper", "--fast", "--workers", "2", "--quiet"],
}


def _group(pgid):
    out = subprocess.run(["ps", "-o", "pid=,ppid=,stat=,comm=", "-g", str(pgid)],
                         capture_output=True, text=True).stdout
    rows = [line.split(None, 3) for line in out.splitlines() if line.strip()]
    return [r for r in rows if not r[2].startswith("Z")]  # zombies are gone already


def _start(name, tmp_path, env=None):
    """Start a command with a cache of its own (an empty cache: nothing is reused, so the
    run lasts)."""
    out = tmp_path / name
    env = env or dict(os.environ, VEHSTAB_CACHE=str(tmp_path / f"cache_{name}"))
    p = subprocess.Popen([sys.executable, "-m", "vehstab", *COMMANDS[name], "--out", str(out)],
                         start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, cwd=tmp_path, env=env)
    return p, out


def _wait_for(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.2)
    return False


def _workers_running(p):
    # the parent, multiprocessing's resource tracker (or Dask's nanny side) and a worker
    return len(_group(p.pid)) >= 3


def _end_all(procs, sig):
    """Each run ended by ``sig`` once its workers run; then what is left of each."""
    ended = {}
    pending = dict(procs)
    end = time.monotonic() + 120
    while pending and time.monotonic() < end:
        for name, (p, _out) in list(pending.items()):
            if _workers_running(p):
                time.sleep(0.5)  # let the work start
                os.kill(p.pid, sig if not isinstance(sig, dict) else sig[name])
                ended[name] = pending.pop(name)
            elif p.poll() is not None:
                pytest.fail(f"{name} ended before its workers ran: {p.stderr.read()}")
        time.sleep(0.1)
    assert not pending, {k: _group(p.pid) for k, (p, _) in pending.items()}
    left = {}
    for name, (p, out) in ended.items():
        try:
            err = p.communicate(timeout=30)[1].decode()
        except subprocess.TimeoutExpired:
            err = "(still running)"
        gone = _wait_for(lambda p=p: not _group(p.pid), 10)
        left[name] = (p.returncode, err, gone, _group(p.pid), out.exists())
        for row in _group(p.pid):  # never leave a process behind, whatever failed
            try:
                os.kill(int(row[0]), signal.SIGKILL)
            except ProcessLookupError:
                pass
    return left


def test_sigterm_and_sighup_end_a_run_as_ctrl_c_does(tmp_path):
    procs = {name: _start(name, tmp_path) for name in COMMANDS}
    sigs = {name: signal.SIGHUP if name == "region" else signal.SIGTERM for name in procs}
    res = _end_all(procs, sigs)
    for name, (rc, err, gone, left, out_exists) in res.items():
        expect = 129 if name == "region" else 143
        assert rc == expect, (name, rc, err)
        assert err.strip().splitlines()[-1].endswith("workers stopped, no output written"), \
            (name, err)
        assert "Traceback" not in err, (name, err)
        assert gone, (name, left)
        assert not out_exists, name


def test_sigkill_of_the_parent_leaves_no_worker(tmp_path):
    procs = {name: _start(name, tmp_path) for name in ("region", "sweep", "mpc", "verify",
                                                      "paper")}
    res = _end_all(procs, signal.SIGKILL)
    for name, (rc, _err, gone, left, out_exists) in res.items():
        assert rc == -signal.SIGKILL
        assert gone, (name, left)
        assert not out_exists, name


def test_a_compiler_started_by_a_worker_dies_with_the_run(tmp_path):
    """With an empty cache the workers compile CasADi Functions with gcc; SIGKILL of the
    parent while a compiler runs leaves neither the worker nor the compiler."""
    env = dict(os.environ, VEHSTAB_CACHE=str(tmp_path / "cache"))
    p, out = _start("region", tmp_path, env)

    def compiling():
        return any(r[3].strip() in ("cc1", "gcc", "cc", "as", "collect2", "ld")
                   and r[1] != str(p.pid) for r in _group(p.pid))

    try:
        assert _wait_for(compiling, 90), _group(p.pid)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        assert _wait_for(lambda: not _group(p.pid), 10), _group(p.pid)
        assert not out.exists()
    finally:
        for row in _group(p.pid):
            try:
                os.kill(int(row[0]), signal.SIGKILL)
            except ProcessLookupError:
                pass

"""Ctrl-C in a terminal during ``kneemko run --workers 2`` (issue 13): the terminal sends
SIGINT to the whole process group, the local workers included. The command stops, says
nothing was written, prints no traceback (a worker killed by the signal made its nanny
print some) and leaves no worker behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

ISB = ["dataSample_NTU_walking", "dataSample_OTTAWA_walking"]


@pytest.mark.skipif(os.name != "posix", reason="process groups and SIGINT")
def test_ctrl_c_on_the_process_group_stops_cleanly(shared_data, tmp_path):
    import psutil

    files = [str(shared_data / "isb_sta" / f"{s}.mat") for s in ISB]
    out, err_path = tmp_path / "results", tmp_path / "stderr.txt"
    cmd = [sys.executable, "-c", "import sys; from kneemko.cli import main; sys.exit(main())",
           "run", *files, "--models", "none", "--sensitivity", "400", "--candidates", "5000",
           "--workers", "2", "--out", str(out)]
    with open(err_path, "wb") as err:
        # Its own process group, SIGINT handled as in a terminal (not ignored as in a
        # background job).
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        try:
            deadline = time.monotonic() + 120
            while b"sensitivity runs" not in err_path.read_bytes():
                assert proc.poll() is None and time.monotonic() < deadline, \
                    err_path.read_text()
                time.sleep(0.1)
            workers = psutil.Process(proc.pid).children(recursive=True)
            os.killpg(proc.pid, signal.SIGINT)
            rc = proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
    text = err_path.read_text()
    assert rc == 130 and "nothing was written" in text, text
    assert "Traceback" not in text and "killing" not in text, text
    assert not out.exists()
    def alive(p):
        try:  # gone between the two questions: not alive
            return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    # A loaded machine (CI beside other work) can take seconds to end them.
    deadline = time.monotonic() + 30
    while any(alive(p) for p in workers):
        assert time.monotonic() < deadline, "a worker outlived the command"
        time.sleep(0.2)

"""A local Ray cluster's processes end with the driver that started it
(``jcount.cluster.connect``), even when the driver is killed with SIGKILL."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# A local cluster's processes end with the driver, except Ray's two agents (the raylet's
# children), which outlive a driver killed with SIGKILL and ignore SIGTERM. A watchdog
# started beside the cluster kills what it started once the driver is gone (each pid
# with its start time, so a pid the system gave to another process is left alone).
_WATCHDOG = r"""
import os, signal, sys, time
def started(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None
driver, since = sys.argv[1], sys.argv[2]
procs = list(zip(sys.argv[3::2], sys.argv[4::2]))
while started(driver) == since:
    time.sleep(1)
for pid, t in procs:
    if started(pid) == t:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except OSError:
            pass
"""


def proc_stat(pid: int) -> list[str] | None:
    """/proc/PID/stat's fields after the command name (state, ppid, ...), or None."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := proc_stat(int(entry.name))) is not None:
            children.setdefault(int(stat[1]), []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def reap_with_this_process() -> None:
    """Start the watchdog of the local cluster just started (Linux: /proc; elsewhere
    nothing)."""
    me = proc_stat(os.getpid())
    if me is None:
        return
    args = [str(os.getpid()), me[19]]
    for pid in descendants(os.getpid()):
        stat = proc_stat(pid)
        if stat is not None:
            args += [str(pid), stat[19]]
    subprocess.Popen([sys.executable, "-c", _WATCHDOG, *args], start_new_session=True,
                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL)

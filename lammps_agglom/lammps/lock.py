"""The run lock: no two live runs write the same file.

Each folder that holds a run's outputs has one lock file, LOCK_NAME, listing the live runs
that write there: their process (pid, host, start time), command line and files. A run that
starts reads it (under flock, so two runs starting together take turns), drops the runs
whose process is gone (a SIGKILLed run leaves its entry; the kernel's start time of the pid
tells a reused pid from it), and refuses to start when a live one holds any of its files;
otherwise it adds itself. It removes itself at its end (the lock file goes with the last
entry). Two runs in one folder with files of their own (other -var history, summary,
dump_file and -log, no restarts in common) may run side by side.
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import time

LOCK_NAME = ".lammps-agglom.lock"


def _stat(pid):
    """(state, start time in clock ticks since boot) of process pid, or (None, None)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return fields[0], int(fields[19])
    except (OSError, ValueError, IndexError):
        return None, None


def _start_time(pid):
    return _stat(pid)[1]


def _alive(entry, host):
    if entry.get("host") != host:
        return True  # another machine's process: it cannot be seen from here
    try:
        os.kill(entry["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    except (KeyError, TypeError, OverflowError):
        return False
    state, start = _stat(entry["pid"])
    if state in ("Z", "X"):  # exited, not yet reaped by its parent
        return False
    return entry.get("start") in (None, start)


class _Locked:
    """The lock file of one folder, opened and flocked; the same inode as the path (a run
    that removed the file while this one waited is seen and the file opened again)."""

    def __init__(self, folder):
        self.path = os.path.join(folder, LOCK_NAME)

    def __enter__(self):
        while True:
            self.fh = open(self.path, "a+")
            fcntl.flock(self.fh, fcntl.LOCK_EX)
            try:
                if os.fstat(self.fh.fileno()).st_ino == os.stat(self.path).st_ino:
                    return self
            except FileNotFoundError:
                pass
            self.fh.close()

    def entries(self):
        self.fh.seek(0)
        try:
            data = json.loads(self.fh.read() or "[]")
        except ValueError:
            return []
        return [e for e in data if isinstance(e, dict)] if isinstance(data, list) else []

    def write(self, entries):
        if not entries:
            os.remove(self.path)
            return
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(json.dumps(entries, indent=1))
        self.fh.flush()

    def __exit__(self, *exc):
        self.fh.close()


class RunLock:
    """The entries this run holds; release() removes them."""

    def __init__(self, folders, me):
        self.folders, self.me = folders, me

    def release(self):
        for folder in self.folders:
            try:
                with _Locked(folder) as lk:
                    lk.write([e for e in lk.entries() if e != self.me])
            except OSError:
                pass  # the folder went away or became read-only: nothing to release there
        self.folders = []


def acquire(files, command):
    """(RunLock, None), or (None, the message naming the run that holds one of `files`)."""
    files = sorted({os.path.realpath(f) for f in files})
    folders = sorted({os.path.dirname(f) for f in files})
    host, pid = socket.gethostname(), os.getpid()
    me = dict(pid=pid, host=host, start=_start_time(pid), command=command[:300],
              since=time.strftime("%Y-%m-%d %H:%M:%S"), files=files)
    taken = []
    for folder in folders:
        try:
            with _Locked(folder) as lk:
                live = [e for e in lk.entries() if _alive(e, host)]
                other = next((e for e in live if set(e.get("files", ())) & set(files)), None)
                if other is not None:
                    lk.write(live)
                    RunLock(taken, me).release()
                    return None, _held_message(other, files, host, lk.path)
                lk.write(live + [me])
                taken.append(folder)
        except OSError:
            continue  # a folder where no new file can be made (existing outputs only): unlocked
    return RunLock(taken, me), None


def _held_message(other, files, host, path):
    shared = sorted(set(other.get("files", ())) & set(files))
    name = os.path.relpath(shared[0]) if shared else "a file of this run"
    gone = "" if other.get("host") == host else (
        f"; if that run is gone, delete {os.path.relpath(path)}")
    return (f"{name} is being written by another run: process {other.get('pid')} on "
            f"{other.get('host')} since {other.get('since')} ({other.get('command')}); wait "
            "for it to end, or give this run files of its own (another folder, or other "
            f"-var history, summary, dump_file and -log){gone}")

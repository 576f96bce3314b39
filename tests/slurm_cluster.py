"""A one-node Slurm cluster on localhost for the tests: munged, slurmctld and slurmd started in a temporary folder
with a generated slurm.conf and munge key, and stopped after.

Everything lives under the folder (state, spool, logs, pid files, the munge socket) and the daemons listen on
ports picked free at start, so the cluster touches nothing of the machine's own Slurm or munge and two test runs
can share a machine. The node is this machine as `slurmd -C` sees it (CPUs, memory); SlurmUser is root, process
tracking by /proc (proctrack/linuxproc) and no task plugin (task/none): no cgroups are needed, as in a container.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

DAEMONS = ("munged", "slurmctld", "slurmd")
CLIENTS = ("sbatch", "squeue", "scontrol", "sinfo")


def missing_binaries() -> list[str]:
    """The Slurm and munge programs not found (on PATH or in /usr/sbin, where Debian puts the daemons)."""
    return [b for b in DAEMONS + CLIENTS + ("munge",) if find(b) is None]


def find(name: str) -> str | None:
    return shutil.which(name) or next((str(p) for p in (Path("/usr/sbin") / name,) if os.access(p, os.X_OK)),
                                      None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_line() -> str:
    """This machine as `slurmd -C` describes it (CPUs, sockets, cores, memory), named localhost."""
    p = subprocess.run([find("slurmd"), "-C"], capture_output=True, text=True, timeout=60)
    line = next((x for x in p.stdout.splitlines() if x.startswith("NodeName=")), "")
    fields = dict(kv.split("=", 1) for kv in line.split() if "=" in kv)
    cpus = fields.get("CPUs", str(os.cpu_count() or 1))
    memory = fields.get("RealMemory", "1000")
    keep = " ".join(f"{k}={fields[k]}" for k in ("Boards", "SocketsPerBoard", "CoresPerSocket", "ThreadsPerCore")
                    if k in fields)
    return f"NodeName=localhost NodeAddr=127.0.0.1 CPUs={cpus} {keep} RealMemory={memory} State=UNKNOWN"


class Cluster:
    """The running cluster: `env` holds SLURM_CONF for the commands that talk to it."""

    def __init__(self, root: Path):
        self.root = root
        self.conf = root / "slurm.conf"
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}
        self.pids: list[Path] = []

    def start(self, timeout: float = 60) -> None:
        r = self.root
        for d in ("munge", "state", "spool", "log"):
            (r / d).mkdir(parents=True, exist_ok=True)
        (r / "munge").chmod(0o700)
        key = r / "munge" / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o600)
        sock = r / "munge" / "munge.sock"
        subprocess.run([find("munged"), "--force", f"--key-file={key}", f"--socket={sock}",
                        f"--pid-file={r / 'munge' / 'munged.pid'}", f"--log-file={r / 'munge' / 'munged.log'}",
                        f"--seed-file={r / 'munge' / 'seed'}"], check=True, timeout=30)
        self.pids.append(r / "munge" / "munged.pid")
        self.conf.write_text(f"""\
ClusterName=hlrtest
SlurmctldHost=localhost
SlurmctldPort={free_port()}
SlurmdPort={free_port()}
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={sock}
SlurmUser=root
SlurmdUser=root
StateSaveLocation={r / 'state'}
SlurmdSpoolDir={r / 'spool'}
SlurmctldPidFile={r / 'slurmctld.pid'}
SlurmdPidFile={r / 'slurmd.pid'}
SlurmctldLogFile={r / 'log' / 'slurmctld.log'}
SlurmdLogFile={r / 'log' / 'slurmd.log'}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
KillWait=5
Waittime=0
{node_line()}
PartitionName=batch Nodes=localhost Default=YES MaxTime=INFINITE State=UP
""")
        subprocess.run([find("slurmctld"), "-f", str(self.conf)], check=True, env=self.env, timeout=30)
        self.pids.append(r / "slurmctld.pid")
        subprocess.run([find("slurmd"), "-f", str(self.conf), "-N", "localhost"], check=True, env=self.env,
                       timeout=30)
        self.pids.append(r / "slurmd.pid")
        deadline = time.monotonic() + timeout
        state = ""
        while time.monotonic() < deadline:
            p = subprocess.run([find("sinfo"), "-h", "-N", "-o", "%T"], capture_output=True, text=True,
                               env=self.env, timeout=30)
            state = (p.stdout + p.stderr).strip()
            if re.fullmatch(r"idle\*?|idle", state):
                return
            time.sleep(0.5)
        raise RuntimeError(f"the test cluster's node did not come up within {timeout:.0f} s (sinfo: {state!r}); "
                           f"logs in {r / 'log'}:\n{self.logs()}")

    def logs(self) -> str:
        out = []
        for f in sorted((self.root / "log").glob("*.log")) + [self.root / "munge" / "munged.log"]:
            if f.exists():
                out.append(f"--- {f}\n" + "\n".join(f.read_text(errors="replace").splitlines()[-20:]))
        return "\n".join(out)

    def stop(self) -> None:
        """Stops the daemons this cluster started (by their pid files: nothing else), slurmd first."""
        for pid_file in reversed(self.pids):
            try:
                pid = int(pid_file.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                continue
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                continue
            for _ in range(100):
                try:
                    os.kill(pid, 0)
                except ProcessLookupError:
                    break
                time.sleep(0.1)
            else:
                os.kill(pid, signal.SIGKILL)

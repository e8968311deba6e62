"""Slurm submission: an array job whose every task runs ``lqrrepro work -j J`` on one queue.

The batch script is a template (no submitit: the tasks run a command line, not pickled Python, so a
plain ``sbatch`` script is easier to read, to keep with the results and to resubmit by hand). Each
array task asks for one node's ``J`` CPUs and ``exec``s the worker pool, so the batch shell *is* the
pool and Slurm's warning signal reaches it:

* ``--signal=B:USR1@GRACE``: ``GRACE`` seconds before the time limit (or a preemption with a grace
  time) Slurm sends SIGUSR1 to the pool, which stops like on Ctrl-C: every worker checkpoints its
  cohort and releases its runs back to ``queued`` without spending an attempt (:mod:`lqrrepro.work`).
  Another task, a requeued one or a later submission resumes them from the shared checkpoint directory.
* A task killed without warning (node failure, ``scancel`` with SIGKILL, out of memory) stops
  heartbeating; after the lease its runs are claimed by another worker (the store's lease rules).
* ``--requeue`` lets Slurm requeue a preempted task; ``--open-mode=append`` keeps its log.

The functional core is :func:`batch_script` (a :class:`SlurmJob` to the script's text);
:func:`submit` hands a script to ``sbatch``. Neither prints.
"""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lqrrepro.errors import LqrreproError

WARNING_SIGNAL = "USR1"
"the signal Slurm sends GRACE seconds before the time limit; lqrrepro work checkpoints and releases on it"
DEFAULT_GRACE_S = 300
"seconds between the warning signal and the kill: a cohort's checkpoint holds its replay memories"

_TIME = re.compile(
    r"^(?:(?P<days>\d+)-(?P<dh>\d+)(?::(?P<dm>\d+)(?::(?P<ds>\d+))?)?"  # D-H, D-H:M, D-H:M:S
    r"|(?P<h>\d+):(?P<m>\d+):(?P<s>\d+)|(?P<mm>\d+):(?P<ss>\d+)|(?P<minutes>\d+))$"  # H:M:S, M:S, M
)


class SlurmError(LqrreproError):
    """A Slurm submission that cannot work (bad option, no sbatch, sbatch refused)."""


def time_limit_s(text: str) -> int:
    """Seconds of a Slurm ``--time`` value (``M``, ``M:S``, ``H:M:S``, ``D-H``, ``D-H:M``, ``D-H:M:S``).

    >>> time_limit_s("1:30:00"), time_limit_s("90"), time_limit_s("2-0")
    (5400, 5400, 172800)
    """
    m = _TIME.match(text.strip())
    if not m:
        raise SlurmError(
            f"--time {text!r} is not a Slurm time limit; use H:MM:SS, minutes, or D-HH:MM:SS (e.g. 4:00:00)"
        )
    g = {k: int(v) for k, v in m.groupdict().items() if v is not None}
    if "days" in g:
        seconds = g["days"] * 86400 + g["dh"] * 3600 + g.get("dm", 0) * 60 + g.get("ds", 0)
    elif "h" in g:
        seconds = g["h"] * 3600 + g["m"] * 60 + g["s"]
    elif "mm" in g:
        seconds = g["mm"] * 60 + g["ss"]
    else:
        seconds = g["minutes"] * 60
    if seconds <= 0:
        raise SlurmError(f"--time {text!r}: the time limit must be positive")
    return seconds


def lqrrepro_command() -> list[str]:
    """How a batch task starts this lqrrepro: the console script beside this interpreter, or ``python -c``."""
    script = Path(sys.executable).parent / "lqrrepro"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "from lqrrepro.cli import main; main()"]


@dataclass(frozen=True)
class SlurmJob:
    """Everything the batch script says. Paths should be absolute: tasks start on other nodes."""

    db_url: str
    tasks: int
    "array tasks; each runs one worker pool on one node"
    jobs: int
    "worker processes per task (``work -j``), and the CPUs each task asks for"
    time: str
    "Slurm time limit of each task"
    checkpoint_dir: Path
    log_dir: Path
    workdir: Path
    partition: str | None = None
    account: str | None = None
    qos: str | None = None
    mem: str | None = None
    job_name: str = "lqrrepro"
    max_running: int | None = None
    "at most this many tasks at once (``--array=...%M``)"
    grace_s: int = DEFAULT_GRACE_S
    cohort: int | None = None
    lease_s: float | None = None
    device: str = "cpu"
    requeue: bool = True
    sbatch_args: tuple[str, ...] = ()
    "further ``#SBATCH`` options, verbatim (e.g. ``--gres=gpu:1``)"
    command: tuple[str, ...] = field(default_factory=lambda: tuple(lqrrepro_command()))


def check_job(job: SlurmJob) -> None:
    """Refuse a job that cannot work, with a one-line :class:`SlurmError`."""
    if job.tasks < 1:
        raise SlurmError(f"--tasks {job.tasks}: need at least one array task")
    if job.jobs < 1:
        raise SlurmError(f"-j {job.jobs}: need at least one worker per task")
    if job.max_running is not None and job.max_running < 1:
        raise SlurmError(f"--max-running {job.max_running}: at least one task must run")
    limit = time_limit_s(job.time)
    if not 0 < job.grace_s < limit:
        raise SlurmError(
            f"--grace {job.grace_s}: the warning must come after the start and before the time limit "
            f"({limit} s); use 1..{limit - 1}"
        )
    if job.db_url.startswith("sqlite") and job.tasks > 1:
        raise SlurmError(
            f"--tasks {job.tasks} with a SQLite database: SQLite serves one host; "
            "use a PostgreSQL URL (--db postgresql+psycopg://...) or --tasks 1"
        )
    for arg in job.sbatch_args:
        if not arg.startswith("-") or "\n" in arg:
            raise SlurmError(f"--sbatch-arg {arg!r}: give one sbatch option, e.g. --gres=gpu:1")


def batch_script(job: SlurmJob) -> str:
    """The ``sbatch`` script of ``job`` (checked with :func:`check_job`)."""
    check_job(job)
    array = f"0-{job.tasks - 1}" + (f"%{job.max_running}" if job.max_running else "")
    directives = [
        f"--job-name={job.job_name}",
        f"--array={array}",
        "--nodes=1",
        "--ntasks=1",
        f"--cpus-per-task={job.jobs}",
        f"--time={job.time}",
        f"--signal=B:{WARNING_SIGNAL}@{job.grace_s}",
        f"--output={job.log_dir / '%x_%A_%a.out'}",
        "--open-mode=append",
        f"--chdir={job.workdir}",
    ]
    if job.requeue:
        directives.append("--requeue")
    for flag, value in (("partition", job.partition), ("account", job.account), ("qos", job.qos),
                        ("mem", job.mem)):  # fmt: skip
        if value:
            directives.append(f"--{flag}={value}")
    directives.extend(job.sbatch_args)
    work = [*job.command, "work", "-j", str(job.jobs), "--checkpoint-dir", str(job.checkpoint_dir)]
    if job.cohort is not None:
        work += ["--cohort", str(job.cohort)]
    if job.lease_s is not None:
        work += ["--lease", f"{job.lease_s:g}"]
    if job.device != "cpu":
        work += ["--device", job.device]
    lines = [
        "#!/bin/bash",
        f"# lqrrepro submit slurm: {job.tasks} array task(s), each `lqrrepro work -j {job.jobs}` on one",
        f"# queue. SIG{WARNING_SIGNAL} {job.grace_s} s before the time limit: the workers checkpoint and",
        "# release their runs; other tasks (or a later submission) resume them from the checkpoints.",
        *[f"#SBATCH {shlex.quote(d)}" for d in directives],
        "set -eu",
        f"mkdir -p {shlex.quote(str(job.checkpoint_dir))}",
        f"export LQRREPRO_DB={shlex.quote(job.db_url)}",
        "export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1",
        'echo "lqrrepro task ${SLURM_ARRAY_TASK_ID:-0} of job ${SLURM_ARRAY_JOB_ID:-?} on $(hostname)"',
        "# exec: the pool replaces this shell, so the batch step's signal reaches it",
        "exec " + shlex.join(work),
        "",
    ]
    return "\n".join(lines)


def submit(script: str, *, sbatch: str = "sbatch", extra_args: Sequence[str] = ()) -> str:
    """Submit ``script`` with ``sbatch --parsable``; the array job's id."""
    exe = shutil.which(sbatch)
    if exe is None:
        raise SlurmError(f"{sbatch} not found on PATH: run this on a Slurm login node, or use --dry-run")
    try:
        out = subprocess.run(
            [exe, "--parsable", *extra_args], input=script, capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        raise SlurmError("sbatch did not answer within 120 s (is slurmctld reachable?)") from None
    if out.returncode != 0:
        lines = [ln for ln in (out.stderr or out.stdout).strip().splitlines() if ln.strip()]
        raise SlurmError(f"sbatch refused the job: {lines[-1] if lines else f'exit code {out.returncode}'}")
    return out.stdout.strip().split(";")[0]

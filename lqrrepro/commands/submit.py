"""``lqrrepro submit slurm``: work the queue with a Slurm array job."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from lqrrepro.commands._context import db_url
from lqrrepro.paths import DEFAULT_CHECKPOINT_DIR, make_dir
from lqrrepro.slurm import DEFAULT_GRACE_S, SlurmError, SlurmJob, batch_script, submit
from lqrrepro.store.engine import absolute_url

submit_app = typer.Typer(no_args_is_help=True, help="Work the queue on a cluster's batch scheduler.")


@submit_app.command("slurm")
def slurm(
    ctx: typer.Context,
    tasks: int = typer.Option(1, "--tasks", "-n", help="array tasks, one worker pool on one node each"),
    jobs: int = typer.Option(1, "-j", "--jobs", help="worker processes per task (= --cpus-per-task)"),
    time_limit: str = typer.Option(..., "--time", "-t", help="time limit per task, e.g. 4:00:00"),
    partition: str = typer.Option(None, "--partition", "-p", help="sbatch --partition"),
    account: str = typer.Option(None, "--account", "-A", help="sbatch --account"),
    qos: str = typer.Option(None, "--qos", help="sbatch --qos"),
    mem: str = typer.Option(None, "--mem", help="memory per task, e.g. 16G (sbatch --mem)"),
    checkpoint_dir: Path = typer.Option(  # noqa: B008
        DEFAULT_CHECKPOINT_DIR, "--checkpoint-dir", help="checkpoints, on a file system every node sees"
    ),
    log_dir: Path = typer.Option(Path("slurm-logs"), "--log-dir", help="task logs and a copy of the script"),  # noqa: B008
    max_running: int = typer.Option(None, "--max-running", help="most tasks at once (--array %M)"),
    grace: int = typer.Option(
        DEFAULT_GRACE_S, "--grace", help="seconds before the time limit that SIGUSR1 asks for a checkpoint"
    ),
    cohort: int = typer.Option(None, "--cohort", help="lqrrepro work --cohort"),
    lease: float = typer.Option(None, "--lease", help="lqrrepro work --lease"),
    device: str = typer.Option("cpu", "--device", help="work --device (with --sbatch-arg=--gres=gpu:1)"),
    job_name: str = typer.Option("lqrrepro", "--job-name", "-J", help="sbatch --job-name"),
    requeue: bool = typer.Option(True, "--requeue/--no-requeue", help="let Slurm requeue a preempted task"),
    sbatch_arg: list[str] = typer.Option([], "--sbatch-arg", help="another #SBATCH option, repeatable"),  # noqa: B006, B008
    dry_run: bool = typer.Option(False, "--dry-run", help="print the batch script, submit nothing"),
) -> None:
    """Submit an array job whose every task runs `lqrrepro work -j J` against this --db.

    Use a PostgreSQL URL that every node can reach (SQLite serves one host: --tasks 1 only) and a
    --checkpoint-dir on a shared file system. SIGUSR1 --grace seconds before the time limit makes each
    task checkpoint and release its runs; other tasks, a requeued one or a later submission resume
    them. A password in the URL is written into the script: prefer ~/.pgpass.

    Example:

    \b
        lqrrepro --db postgresql+psycopg://lab@db.lab/lqrrepro submit slurm \\
            --tasks 8 -j 16 --time 12:00:00 -p cpu --checkpoint-dir /shared/lqrrepro-ckpt
        lqrrepro submit slurm --tasks 1 -j 4 --time 1:00:00 --dry-run
    """
    url = absolute_url(db_url(ctx))
    job = SlurmJob(
        db_url=url, tasks=tasks, jobs=jobs, time=time_limit, checkpoint_dir=checkpoint_dir.resolve(),
        log_dir=log_dir.resolve(), workdir=Path.cwd(), partition=partition, account=account, qos=qos,
        mem=mem, job_name=job_name, max_running=max_running, grace_s=grace, cohort=cohort, lease_s=lease,
        device=device, requeue=requeue, sbatch_args=tuple(sbatch_arg),
    )  # fmt: skip
    script = batch_script(job)
    if dry_run:
        typer.echo(script, nl=False)
        return
    from lqrrepro.store import Store

    with Store.open(url, create=False) as store:
        claimable, running = store.work_left()
        where = store.url
    if claimable == 0 and running == 0:
        raise SlurmError(f"nothing is queued in {where}: queue runs first (lqrrepro queue ...)")
    make_dir(job.log_dir, f"--log-dir {job.log_dir}")
    copy = job.log_dir / f"{job_name}-{time.strftime('%Y%m%d-%H%M%S')}.sbatch"
    copy.write_text(script)
    job_id = submit(script)
    typer.echo(
        f"Submitted array job {job_id}: {tasks} task(s) x {jobs} worker(s) on {where} "
        f"({claimable} runs claimable); script {copy}; logs {job.log_dir}/{job_name}_{job_id}_*.out"
    )
    typer.echo("Watch with: lqrrepro status --watch    Stop with: scancel --batch --signal=USR1 " + job_id)

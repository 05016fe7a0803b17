"""Many replays at once (``biomech-ekf batch``): a process pool on this machine, or Ray tasks on a cluster.

Every bag (a subdirectory of the input folder holding ``metadata.yaml``) is replayed exactly as
``biomech-ekf replay`` does (:func:`~biomech_ekf.pipeline.replay.replay_bag`), into
``OUT/<bag name>``. Each replay runs in a worker process whose BLAS and OpenMP pools are limited
to one thread (the filter's matrices are small: one thread per core beats threads fighting over
the cores). A bag whose replay fails gets a row with the error and never stops the others; a
worker that dies (a crash in native code) fails only its own bag: the bags it took down with it
are run again, one pool each. The output is written to ``OUT/<name>.partial`` and renamed when
the replay has finished, so a re-run skips exactly the bags already done.

``ray``: the same jobs as Ray tasks (one CPU each) on the cluster at an address, or on a local
Ray instance (``"local"``); the bags and the output folder must be reachable at the same paths
from every node, and ``biomech_ekf`` installed there. Ray is the optional extra ``[cluster]``.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import cache
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from biomech_ekf.errors import BagError, BiomechEkfError, ConfigError

#: What the workers set before NumPy, SciPy and Pinocchio load: one BLAS / OpenMP thread.
ONE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
PARTIAL_SUFFIX = ".partial"

DONE, SKIPPED, FAILED = "done", "skipped", "failed"


@dataclass(frozen=True)
class BatchOptions:
    """How every bag is replayed (the options of ``biomech-ekf replay``)."""

    model_file: str | None = None  # None: the default model (the full body)
    params_file: str | None = None  # ROS 2 parameter YAML (config/fusion.yaml format)
    variant: str | None = None  # markers, gyro or full; None: the parameter file's
    marker_topic: str = "/markers"
    estimated_markers: bool = True


@dataclass(frozen=True)
class BatchJob:
    """One replay: a bag into an output bag (plain paths, so it pickles to any worker)."""

    bag: Path
    out: Path
    options: BatchOptions


@dataclass(frozen=True)
class BagSummary:
    """One row of the batch table. ``duration_s`` is the recording's, ``wall_s`` the replay's
    (reading, filtering, writing); ``error`` is set when ``status`` is ``failed``."""

    bag: str
    status: str
    duration_s: float = float("nan")
    wall_s: float = float("nan")
    estimates: int = 0
    resets: int = 0
    gated_markers: int = 0
    gated_imu_samples: int = 0
    error: str = ""

    @property
    def real_time_factor(self) -> float:
        """Recording seconds per replay second (nan if not replayed)."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("nan")


# ---------------------------------------------------------------------- planning
def find_bags(bag_dir: str | Path) -> tuple[list[Path], list[Path]]:
    """(rosbag2 recordings directly under ``bag_dir``, other entries there), both sorted.

    BagError when ``bag_dir`` is not a folder or holds no recording.
    """
    root = Path(bag_dir).expanduser()
    if not root.is_dir():
        raise BagError(f"{str(root)!r} is not a folder of rosbag2 recordings")
    entries = sorted(p for p in root.iterdir() if not p.name.startswith("."))
    bags = [p for p in entries if p.is_dir() and (p / "metadata.yaml").is_file()]
    if not bags:
        raise BagError(f"{str(root)!r} holds no rosbag2 recording (no subfolder with a metadata.yaml)")
    return bags, [p for p in entries if p not in bags]


def is_finished(out: Path) -> bool:
    """Whether an output bag was completed (a replay renames it into place when done)."""
    return (out / "metadata.yaml").is_file()


def plan_jobs(bags: Iterable[Path], out_dir: str | Path, options: BatchOptions) -> list[BatchJob]:
    """One job per bag, into ``out_dir/<bag name>``."""
    out_root = Path(out_dir).expanduser()
    return [BatchJob(bag, out_root / bag.name, options) for bag in bags]


# ---------------------------------------------------------------------- one replay (in a worker)
def limit_threads() -> None:
    """One BLAS / OpenMP thread in this process (a worker's initialiser)."""
    os.environ.update(ONE_THREAD_ENV)
    from threadpoolctl import threadpool_limits

    import biomech_ekf.pipeline.pipeline  # noqa: F401  (NumPy, SciPy, Pinocchio loaded, then limited)

    threadpool_limits(limits=1)


@cache
def _setup(options: BatchOptions) -> tuple[Any, Any, dict[str, Any], dict[str, Any]]:
    """(model, pipeline config, gyro biases, parameter values) of the options, once per worker."""
    from biomech_ekf.model.body_model import BodyModel
    from biomech_ekf.pipeline import parameters

    values = parameters.check_values(parameters.read_parameter_file(options.params_file) if options.params_file else {})
    config = parameters.with_variant(parameters.pipeline_config(values), options.variant)
    model = BodyModel.load(options.model_file or parameters.default_model_file())
    gyro_bias: dict[str, Any] = {}
    if values["calibration_file"]:
        from biomech_ekf.calibration.calibration_file import load_calibration

        calibration = load_calibration(values["calibration_file"], model)
        model, gyro_bias = model.with_imus(calibration.imu_specs(model)), calibration.gyro_bias
    return model, config, gyro_bias, values


def run_job(job: BatchJob) -> BagSummary:
    """Replay one bag into ``job.out`` (via ``<out>.partial``); every error becomes a failed row."""
    from biomech_ekf.bag.reader import bag_contents
    from biomech_ekf.pipeline.replay import replay_bag

    partial = job.out.with_name(job.out.name + PARTIAL_SUFFIX)
    start = time.perf_counter()
    duration_s = float("nan")
    if job.out.exists():
        return BagSummary(
            job.bag.name,
            FAILED,
            error=f"{str(job.out)!r} exists but is not a finished bag: delete it to replay this bag",
        )
    try:
        shutil.rmtree(partial, ignore_errors=True)  # what an interrupted run left
        model, config, gyro_bias, values = _setup(job.options)
        start = time.perf_counter()  # the replay's time, not the model's loading (once per worker)
        contents = bag_contents(job.bag)
        duration_s = (contents.end_ns - contents.start_ns) / 1e9
        result = replay_bag(
            job.bag,
            model,
            config,
            gyro_bias,
            marker_topic=job.options.marker_topic,
            zero_is_occluded=values["markers.zero_is_occluded"],
            out=partial,
            estimated_markers=job.options.estimated_markers,
        )
        stats = result.pipeline.stats
        if not result.count:
            raise BiomechEkfError(f"no estimate produced: {result.pipeline.status_message}")
        partial.rename(job.out)
    except Exception as exc:  # one bag's failure is its row, never the batch's
        shutil.rmtree(partial, ignore_errors=True)
        return BagSummary(job.bag.name, FAILED, duration_s, time.perf_counter() - start, error=_one_line(exc))
    return BagSummary(
        job.bag.name,
        DONE,
        duration_s,
        time.perf_counter() - start,
        estimates=result.count,
        resets=stats.resets,
        gated_markers=sum(stats.gated_markers.values()),
        gated_imu_samples=sum(c.gated for c in stats.sources.values() if c.imu),
    )


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if isinstance(exc, BiomechEkfError) else f"{type(exc).__name__}: {text}"


# ---------------------------------------------------------------------- executors
Progress = Callable[[BagSummary], None]


def run_pool(
    jobs: Sequence[BatchJob], workers: int, on_done: Progress, task: Callable[[BatchJob], BagSummary] = run_job
) -> list[BagSummary]:
    """The jobs in a pool of ``workers`` spawned processes (one BLAS thread each), in job order.

    ``task`` runs one job in a worker (a module-level function, so it pickles). Jobs lost to a
    worker that died are run again in a pool of their own, so that only the bag that kills its
    worker fails (with that as its error).
    """
    results: dict[int, BagSummary] = {}
    lost = _pool_round(dict(enumerate(jobs)), workers, task, results, on_done)
    for index in lost:  # again, one per pool: a second death is that bag's own
        again = _pool_round({index: jobs[index]}, 1, task, results, on_done)
        for i in again:
            summary = BagSummary(jobs[i].bag.name, FAILED, error="the worker process died replaying this bag")
            results[i] = summary
            on_done(summary)
    return [results[i] for i in range(len(jobs))]


def _pool_round(
    jobs: dict[int, BatchJob],
    workers: int,
    task: Callable[[BatchJob], BagSummary],
    results: dict[int, BagSummary],
    on_done: Progress,
) -> list[int]:
    """Run ``jobs`` (index → job) in one pool; the indices lost to a dead worker."""
    lost: list[int] = []
    context = get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=context, initializer=limit_threads) as pool:
        futures: dict[Future[BagSummary], int] = {pool.submit(task, job): i for i, job in jobs.items()}
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                index = futures[future]
                try:
                    results[index] = future.result()
                except BrokenProcessPool:
                    lost.append(index)
                    continue
                on_done(results[index])
    return sorted(lost)


def run_ray(jobs: Sequence[BatchJob], address: str, workers: int, on_done: Progress) -> list[BagSummary]:
    """The jobs as Ray tasks (one CPU each) on the cluster at ``address``, or on a local Ray
    instance of ``workers`` CPUs (``"local"``; it is shut down at the end), in job order."""
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--ray needs Ray, which is not installed: pip install 'biomech_ekf[cluster]'") from exc
    started = False
    if not ray.is_initialized():
        runtime_env = {"env_vars": dict(ONE_THREAD_ENV)}
        try:
            if address == "local":
                ray.init(num_cpus=max(1, workers), include_dashboard=False, runtime_env=runtime_env)
            else:
                ray.init(address=address, runtime_env=runtime_env)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"cannot connect to the Ray cluster at {address!r}: {exc}") from exc
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(_ray_task)
        refs = {task.remote(job): i for i, job in enumerate(jobs)}
        results: dict[int, BagSummary] = {}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            index = refs[done[0]]
            try:
                results[index] = ray.get(done[0])
            except Exception as exc:  # the task's worker died (run_job itself never raises)
                results[index] = BagSummary(jobs[index].bag.name, FAILED, error=_one_line(exc))
            on_done(results[index])
        return [results[i] for i in range(len(jobs))]
    finally:
        if started:
            ray.shutdown()


def _ray_task(job: BatchJob) -> BagSummary:
    limit_threads()
    return run_job(job)


# ---------------------------------------------------------------------- the batch
def run_batch(
    bag_dir: str | Path,
    out_dir: str | Path,
    options: BatchOptions | None = None,
    jobs: int | None = None,
    ray_address: str | None = None,
    progress: bool = False,
) -> tuple[list[BagSummary], list[Path]]:
    """Replay every bag of ``bag_dir`` into ``out_dir`` (created); (rows in bag order, ignored entries).

    ``jobs``: parallel replays (default: the number of CPUs). Bags whose output is finished are
    skipped. ``ray_address``: run as Ray tasks instead (``"local"`` or a cluster address).
    ``progress``: one progress bar over the bags.
    """
    from tqdm import tqdm

    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, not {jobs}")
    bags, ignored = find_bags(bag_dir)
    out_root = Path(out_dir).expanduser()
    if out_root.resolve() in {b.resolve() for b in bags}:
        raise ConfigError(f"the output folder {str(out_root)!r} is one of the input bags; choose another --out")
    options = options or BatchOptions()
    _setup(options)  # a bad model or parameter file stops the batch here, with its one-line error
    out_root.mkdir(parents=True, exist_ok=True)
    every = plan_jobs(bags, out_root, options)
    rows: dict[str, BagSummary] = {j.bag.name: BagSummary(j.bag.name, SKIPPED) for j in every if is_finished(j.out)}
    todo = [j for j in every if j.bag.name not in rows]
    workers = min(jobs or os.cpu_count() or 1, max(1, len(todo)))
    with tqdm(total=len(todo), disable=not progress, unit="bag", desc="batch") as bar:

        def on_done(summary: BagSummary) -> None:
            bar.update(1)
            bar.set_postfix_str(f"{summary.bag} {summary.status}")

        if todo:
            ran = run_ray(todo, ray_address, workers, on_done) if ray_address else run_pool(todo, workers, on_done)
            rows.update((r.bag, r) for r in ran)
    return [rows[j.bag.name] for j in every], ignored


def summary_table(rows: Sequence[BagSummary]) -> str:
    """The batch table: one line per bag (the error last), then the counts."""
    header = ("bag", "status", "duration s", "wall s", "x real time", "estimates", "resets", "gated mk", "gated imu")
    lines: list[tuple[str, ...]] = [(*header, "error")]
    for r in rows:
        done, replayed = r.status == DONE, r.status != SKIPPED
        lines.append(
            (
                r.bag,
                r.status,
                _number(r.duration_s, "{:.1f}") if replayed else "",
                _number(r.wall_s, "{:.1f}") if replayed else "",
                _number(r.real_time_factor, "{:.2f}") if done else "",
                *(str(n) if done else "" for n in (r.estimates, r.resets, r.gated_markers, r.gated_imu_samples)),
                r.error,
            )
        )
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    text = [
        "  ".join(
            [
                *(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(line[:-1], widths, strict=True))),
                line[-1],
            ]
        ).rstrip()
        for line in lines
    ]
    counts = ", ".join(f"{sum(r.status == s for r in rows)} {s}" for s in (DONE, SKIPPED, FAILED))
    return "\n".join([*text, f"{counts} of {len(rows)} bags"])


def _number(value: float, fmt: str) -> str:
    return fmt.format(value) if value == value else ""  # nan: not known

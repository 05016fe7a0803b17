"""Issue 11: ``biomech-ekf batch`` (process pool and Ray) gives each bag the output of ``replay``;
a corrupt bag or a dying worker fails only its own row; a re-run skips the finished bags."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from biomech_ekf.bag.reader import iter_raw
from biomech_ekf.cli.main import main
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import parameters
from biomech_ekf.pipeline.batch import (
    DONE,
    FAILED,
    PARTIAL_SUFFIX,
    SKIPPED,
    BagSummary,
    BatchJob,
    BatchOptions,
    plan_jobs,
    run_batch,
    run_job,
    run_pool,
)
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag

MODEL_FILE = Path(__file__).resolve().parents[1] / "config" / "models" / "rigid_body" / "rigid_body.yaml"
BAGS = ("a", "b", "c")


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory: pytest.TempPathFactory, rigid_body_model: BodyModel) -> Path:
    """Three 1.5 s rigid-body bags, a corrupt one (a truncated database), and a stray file."""
    root = tmp_path_factory.mktemp("batch") / "bags"
    for seed, name in enumerate(BAGS):
        config = SimulationConfig(duration_s=1.5, still_s=0.3, onset_s=0.3, seed=seed)
        write_session_bag(simulate_session(rigid_body_model, config), rigid_body_model, root / name)
    corrupt = root / "corrupt"
    corrupt.mkdir()
    shutil.copy(root / "a" / "metadata.yaml", corrupt)
    (corrupt / "a.db3").write_bytes((root / "a" / "a.db3").read_bytes()[:4096])
    (root / "notes.txt").write_text("not a bag")
    return root


@pytest.fixture(scope="module")
def replayed(bag_dir: Path, rigid_body_model: BodyModel, tmp_path_factory: pytest.TempPathFactory) -> dict[str, list]:
    """Every good bag through ``replay_bag`` in this process: name → output messages."""
    out = tmp_path_factory.mktemp("single")
    config = parameters.pipeline_config(parameters.check_values({}))
    for name in BAGS:
        replay_bag(bag_dir / name, rigid_body_model, config, out=out / name)
    return {name: list(iter_raw(out / name)) for name in BAGS}


def _rows(out: str) -> dict[str, str]:
    """bag → its table line, from the printed table."""
    return {
        line.split()[0]: line for line in out.splitlines() if line.split() and line.split()[0] in {*BAGS, "corrupt"}
    }


def test_a_batch_replays_every_bag_and_a_corrupt_one_fails_alone(
    bag_dir: Path, replayed: dict[str, list], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(["batch", str(bag_dir), "--out", str(out), "--jobs", "2", "--model", str(MODEL_FILE), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 1  # a bag failed
    rows = _rows(printed)
    assert "failed" in rows["corrupt"] and "cannot open bag" in rows["corrupt"]
    assert all(" done " in rows[name] for name in BAGS)
    assert "notes.txt" in printed  # ignored, and said so
    for name in BAGS:
        assert list(iter_raw(out / name)) == replayed[name]  # what replay writes, to the byte
    assert sorted(p.name for p in out.iterdir()) == sorted(BAGS)  # nothing for the corrupt bag

    # again: the finished bags are skipped, the corrupt one is tried (and fails) again
    before = {name: (out / name / "metadata.yaml").stat().st_mtime_ns for name in BAGS}
    (out / f"corrupt{PARTIAL_SUFFIX}").mkdir()  # what a killed run leaves: removed, not reused
    rows, ignored = run_batch(bag_dir, out, BatchOptions(model_file=str(MODEL_FILE)), jobs=2)
    assert [r.status for r in rows] == [SKIPPED, SKIPPED, SKIPPED, FAILED] and [p.name for p in ignored] == [
        "notes.txt"
    ]
    assert before == {name: (out / name / "metadata.yaml").stat().st_mtime_ns for name in BAGS}
    assert not (out / f"corrupt{PARTIAL_SUFFIX}").exists()


def test_a_bad_model_file_stops_the_batch_with_one_line(
    bag_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["batch", str(bag_dir), "--out", str(tmp_path / "o"), "--model", str(tmp_path / "none.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("biomech-ekf batch: error:") and "none.yaml" in err and "\n" not in err
    assert not (tmp_path / "o").exists()


def test_an_unfinished_output_is_reported_not_overwritten(bag_dir: Path, tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()  # e.g. an old replay's directory without metadata.yaml
    job = BatchJob(bag_dir / "a", tmp_path / "a", BatchOptions(model_file=str(MODEL_FILE)))
    summary = run_job(job)
    assert summary.status == FAILED and "is not a finished bag: delete it" in summary.error


def _dies_on_b(job: BatchJob) -> BagSummary:
    """A worker task that kills its process on bag b (as a crash in native code would)."""
    if job.bag.name == "b":
        os._exit(3)
    return run_job(job)


def test_a_dying_worker_fails_only_its_own_bag(bag_dir: Path, replayed: dict[str, list], tmp_path: Path) -> None:
    jobs = plan_jobs([bag_dir / name for name in BAGS], tmp_path, BatchOptions(model_file=str(MODEL_FILE)))
    seen: list[str] = []
    rows = run_pool(jobs, 2, lambda row: seen.append(row.bag), task=_dies_on_b)
    assert [r.status for r in rows] == [DONE, FAILED, DONE]
    assert "worker process died" in rows[1].error
    assert sorted(seen) == sorted(BAGS)  # one progress report per bag
    assert list(iter_raw(tmp_path / "a")) == replayed["a"] and list(iter_raw(tmp_path / "c")) == replayed["c"]


def test_ray_tasks_give_the_same_outputs(
    bag_dir: Path, replayed: dict[str, list], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("ray", reason="Ray is the optional extra [cluster]")
    out = tmp_path / "ray"
    argv = ["batch", str(bag_dir), "--out", str(out), "--jobs", "2", "--ray", "local", "--model", str(MODEL_FILE)]
    assert main([*argv, "--quiet"]) == 1
    rows = _rows(capsys.readouterr().out)
    assert "cannot open bag" in rows["corrupt"] and all(" done " in rows[name] for name in BAGS)
    for name in BAGS:
        assert list(iter_raw(out / name)) == replayed[name]

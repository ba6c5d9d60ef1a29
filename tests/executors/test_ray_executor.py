"""``kerchief batch --executor ray`` on a local Ray cluster that the module starts itself.

Truth is the local executor: the same sessions processed by ``run_batch`` must give the
same summaries, metrics tables and mask files through Ray, also when a worker is killed
mid-session (Ray retries; nothing partial may be left in ``derived/``).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import sys
from pathlib import Path

import pandas as pd
import pytest

from kerchief.batch.run import run_batch
from kerchief.cli import main
from kerchief.errors import MissingDependencyError
from kerchief.processing.process import process_session

# The simulator comparison is left out to keep the module quick on two shared cores: it is
# the same deterministic code whichever process runs it.
OPTIONS = {"simulate": False, "seed": 0}
FAST = OPTIONS


def _ray_or_skip():
    return pytest.importorskip("ray", reason="ray is not installed: pip install 'kerchief[ray]'")


@pytest.fixture(scope="module")
def ray_cluster():
    ray = _ray_or_skip()
    # Register this module by value so workers (which cannot import tests/) can run the
    # killing process function below.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sessions(small_twin_session, tmp_path_factory):
    """Four copies of the run's shared small twin session (conftest, recorded once): the
    local/Ray equality and the mid-session kill hold whatever a session's length or size."""
    root = tmp_path_factory.mktemp("ray_batch")
    for n in ("s0", "s1", "s2", "s3"):  # identical inputs are fine: each is processed on its own
        shutil.copytree(small_twin_session, root / n, ignore=shutil.ignore_patterns("derived"))
    return [root / n for n in ("s0", "s1", "s2", "s3")]


def _clear(dirs):
    for d in dirs:
        shutil.rmtree(Path(d) / "derived", ignore_errors=True)


def _outputs(d: Path) -> dict:
    derived = Path(d) / "derived"
    masks = {
        str(p.relative_to(derived)): p.read_bytes()
        for p in sorted((derived / "masks").rglob("*"))
        if p.is_file()
    }
    return {
        "summary": json.loads((derived / "summary.json").read_text()),
        "metrics": pd.read_parquet(derived / "metrics.parquet"),
        "masks": masks,
        "temps": sorted(str(p) for p in derived.rglob(".*.tmp*")),
    }


@pytest.fixture(scope="module")
def local_reference(sessions):
    _clear(sessions)
    result = run_batch(sessions, process_session, OPTIONS, jobs=1)
    assert [o.status for o in result.outcomes] == ["done"] * 4
    return result, {str(d): _outputs(d) for d in sessions}


def _assert_same_as_local(d: Path, reference: dict) -> None:
    got, want = _outputs(d), reference[str(d)]
    assert got["temps"] == []
    assert got["summary"] == want["summary"]
    pd.testing.assert_frame_equal(got["metrics"], want["metrics"])
    assert got["masks"].keys() == want["masks"].keys() and got["masks"]
    assert got["masks"] == want["masks"]


def test_ray_batch_equals_local_batch(ray_cluster, sessions, local_reference):
    from kerchief.batch.ray_tasks import run_batch_ray

    local, reference = local_reference
    _clear(sessions)
    seen = []

    def progress(it):
        for outcome in it:
            seen.append(outcome.session)
            yield outcome

    result = run_batch_ray(sessions, process_session, OPTIONS, progress=progress)
    assert [o.session for o in result.outcomes] == [str(d) for d in sessions]
    assert sorted(seen) == sorted(str(d) for d in sessions)
    assert [o.status for o in result.outcomes] == ["done"] * 4
    for ours, theirs in zip(result.outcomes, local.outcomes, strict=True):
        assert ours.summary == theirs.summary
    assert result.table().equals(local.table())
    for d in sessions:
        _assert_same_as_local(d, reference)
    # the same hash-based skip as the local runner
    again = run_batch_ray(sessions, process_session, OPTIONS, resume=True)
    assert [o.status for o in again.outcomes] == ["skipped"] * 4
    assert [o.summary for o in again.outcomes] == [reference[str(d)]["summary"] for d in sessions]


def test_actor_path_reuses_one_segmenter_and_equals_local(ray_cluster, sessions, local_reference):
    """The SAM-2 streaming path (actors holding a built segmenter), run with the classical one."""
    from kerchief.batch.ray_tasks import run_batch_ray

    _, reference = local_reference
    two = sessions[1:3]
    _clear(two)
    result = run_batch_ray(two, process_session, OPTIONS, use_actors=True, actors=1)
    assert [o.status for o in result.outcomes] == ["done", "done"]
    for d in two:
        _assert_same_as_local(d, reference)


def _kill_once_mid_session(session_dir, **kwargs):
    """Kills its own Ray worker with SIGKILL halfway through the first attempt."""
    marker = Path(session_dir).parent / f"{Path(session_dir).name}.killed"

    def on_frame(done: int, total: int) -> None:
        if done == total // 2 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)

    return process_session(session_dir, on_frame=on_frame, **kwargs)


def test_killed_worker_is_retried_and_leaves_nothing_partial(
    ray_cluster, tmp_path, sessions, local_reference
):
    from kerchief.batch.ray_tasks import run_batch_ray

    _, reference = local_reference
    killed = tmp_path / "k0"
    shutil.copytree(sessions[0], killed, ignore=shutil.ignore_patterns("derived"))
    result = run_batch_ray([killed], _kill_once_mid_session, OPTIONS, max_retries=2)
    assert result.outcomes[0].status == "done", result.to_dict()
    assert (tmp_path / "k0.killed").exists()  # the first attempt really died
    assert not list((killed / "derived").rglob(".*.tmp*"))
    # the retried outputs equal the local executor's on the same inputs
    got = _outputs(killed)
    want = reference[str(sessions[0])]
    drop = ("report",)
    assert {k: v for k, v in got["summary"].items() if k not in drop} == {
        k: v for k, v in want["summary"].items() if k not in drop
    }
    pd.testing.assert_frame_equal(got["metrics"], want["metrics"])
    assert got["masks"] == want["masks"]
    # with no retries left the session is reported as failed, by name, and nothing hangs
    shutil.copytree(sessions[0], tmp_path / "k1", ignore=shutil.ignore_patterns("derived"))
    gave_up = run_batch_ray([tmp_path / "k1"], _kill_once_mid_session, OPTIONS, max_retries=0)
    assert gave_up.outcomes[0].status == "failed"
    assert gave_up.outcomes[0].session == str(tmp_path / "k1")
    assert "Ray worker died 1 time(s)" in gave_up.outcomes[0].error


def test_broken_session_is_reported_and_the_others_finish(ray_cluster, tmp_path, sessions):
    from kerchief.batch.ray_tasks import run_batch_ray

    good = tmp_path / "good"
    broken = tmp_path / "broken"
    shutil.copytree(sessions[1], good, ignore=shutil.ignore_patterns("derived"))
    shutil.copytree(sessions[1], broken, ignore=shutil.ignore_patterns("derived"))
    (broken / "session.json").write_text("{ not json")
    result = run_batch_ray([broken, good], process_session, FAST)
    assert [o.status for o in result.outcomes] == ["failed", "done"]
    assert result.failed[0].session == str(broken)
    assert "session.json" in result.failed[0].error
    assert (good / "derived" / "summary.json").is_file()


def test_cli_batch_with_ray_executor(ray_cluster, tmp_path, sessions, capsys):
    one = tmp_path / "cli"
    shutil.copytree(sessions[0], one, ignore=shutil.ignore_patterns("derived"))
    table = tmp_path / "table"
    code = main(
        ["batch", str(one), "--executor", "ray", "--no-sim", "--table", str(table), "--json"]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert data["done"] == 1 and data["failed"] == []
    assert pd.read_csv(table.with_suffix(".csv"))["status"].tolist() == ["done"]


def test_without_ray_the_executor_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    from kerchief.executors.ray_executor import import_ray

    with pytest.raises(MissingDependencyError, match=r"pip install 'kerchief\[ray\]'"):
        import_ray()


def test_address_without_ray_executor_is_refused(tmp_path, capsys):
    code = main(["batch", str(tmp_path), "--address", "auto"])
    assert code == 2
    assert "--address needs --executor ray" in capsys.readouterr().err


def test_address_none_means_a_private_local_cluster():
    """``--address none`` (as the help offers) starts a local cluster instead of failing."""
    pytest.importorskip("ray", reason="ray is not installed: pip install 'kerchief[ray]'")
    from kerchief.executors.ray_executor import RayConnection

    assert RayConnection("none").address is None and RayConnection("NONE").address is None
    assert RayConnection("auto").address == "auto"

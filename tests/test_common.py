"""The shared mechanics: the n_jobs rule, the parallel map, atomic writes and stable hashes."""

from __future__ import annotations

import os

import pytest

from evsteer.common import atomic_path, leftover_temporaries, parallel_map, resolve_n_jobs, stable_hash


def square(x: int) -> int:
    return x * x


def fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("job 3 failed")
    return x


def pid_of(_: int) -> int:
    return os.getpid()


def test_n_jobs_rule():
    assert resolve_n_jobs(-1) == (os.cpu_count() or 1)
    assert resolve_n_jobs("2") == 2
    for bad in (0, -2, "many", None):
        with pytest.raises(ValueError, match="n_jobs must be"):
            resolve_n_jobs(bad)


@pytest.mark.parametrize("n_jobs", [1, 2, -1])
def test_parallel_map_keeps_the_order_of_the_jobs(n_jobs):
    assert parallel_map(square, list(range(7)), n_jobs) == [x * x for x in range(7)]


def test_parallel_map_runs_in_other_processes_and_raises_the_first_failure():
    assert os.getpid() not in parallel_map(pid_of, [0, 1], 2)
    with pytest.raises(ValueError, match="job 3 failed"):
        parallel_map(fail_on_three, list(range(6)), 2)


def test_atomic_path_renames_on_success_and_removes_on_failure(tmp_path):
    target = tmp_path / "sub" / "out.csv"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".csv" and tmp.name.startswith(".out.")
        tmp.write_text("new")
        assert not target.exists()
    assert target.read_text() == "new"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "new" and list(target.parent.iterdir()) == [target]


def test_leftover_temporaries_find_what_a_killed_writer_left(tmp_path):
    with atomic_path(tmp_path / "rec1.hdf5") as tmp:
        tmp.write_bytes(b"x")
        assert list(leftover_temporaries(tmp_path, "rec*")) == [tmp]
    assert list(leftover_temporaries(tmp_path)) == []


def test_stable_hash_ignores_key_order_and_sees_values():
    assert stable_hash({"a": 1, "b": [1, 2]}) == stable_hash({"b": [1, 2], "a": 1})
    assert stable_hash({"a": 1}) != stable_hash({"a": 2})
    assert len(stable_hash({"a": 1})) == 16

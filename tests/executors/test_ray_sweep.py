"""``kerchief sim sweep --executor ray``: the same rows as the local sweep, in grid order."""

from __future__ import annotations

import json
import logging

import pytest

from kerchief.cli import main
from kerchief.errors import ConfigError
from kerchief.modelling.runs import sweep
from kerchief.sim import SimParams

GRID = {"bending_springs": ["on", "off"], "strategy.rt_m": ["0.04", "0.05"]}


@pytest.fixture(scope="module")
def ray_cluster():
    ray = pytest.importorskip("ray", reason="ray is not installed: pip install 'kerchief[ray]'")
    ray.init(num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    yield ray
    ray.shutdown()


def test_ray_sweep_rows_equal_local_rows(ray_cluster):
    kwargs = dict(duration_s=1.0, floquet=False, progress=False, params=SimParams(settle_s=0.5))
    local = sweep(GRID, **kwargs)
    ray_rows = sweep(GRID, executor="ray", **kwargs)
    assert len(local["rows"]) == 4
    assert ray_rows["rows"] == local["rows"]


def test_bad_point_error_comes_back_as_the_kerchief_error(ray_cluster):
    # validated at run time only on the worker (strategy fields are checked by the strategy)
    with pytest.raises(ConfigError, match="must be a number"):
        sweep(
            {"strategy.rt_m": ["abc"]},
            duration_s=0.5,
            floquet=False,
            progress=False,
            executor="ray",
        )


def test_cli_sweep_with_ray(ray_cluster, capsys):
    code = main(
        [
            "sim",
            "sweep",
            "--grid",
            "bending_springs=on,off",
            "--duration-s",
            "0.5",
            "--no-floquet",
            "--executor",
            "ray",
            "--json",
        ]
    )
    assert code == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["bending_springs"] for r in rows] == ["on", "off"]


def test_sweep_address_without_ray_is_refused(capsys):
    code = main(["sim", "sweep", "--grid", "bending_springs=on", "--address", "auto"])
    assert code == 2
    assert "--address needs --executor ray" in capsys.readouterr().err


def test_unknown_executor_is_refused():
    with pytest.raises(ConfigError, match="executor"):
        sweep({"bending_springs": ["on"]}, executor="dask", progress=False)

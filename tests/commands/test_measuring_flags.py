"""Every measuring flag reaches the ProcessOptions field it names, and no field lacks a flag."""

from __future__ import annotations

import argparse
import dataclasses
import json

import pytest

from kerchief.commands._options import MEASURING_FLAGS, add_processing_options, options_from_args
from kerchief.errors import ConfigError
from kerchief.stage.options import ProcessOptions


def _options(*argv: str, simulate: bool = True) -> ProcessOptions:
    parser = argparse.ArgumentParser()
    add_processing_options(parser, simulate=simulate)
    return options_from_args(parser.parse_args(list(argv)))


def _changed(a: ProcessOptions, b: ProcessOptions) -> set[str]:
    return {
        f.name
        for f in dataclasses.fields(ProcessOptions)
        if getattr(a, f.name) != getattr(b, f.name)
    }


def test_every_option_field_has_its_flag():
    # t90's minimum hold is a summary option: process and batch add it (add_t90_flag)
    assert {f.option for f in MEASURING_FLAGS} | {"t90_min_hold_s"} == {
        f.name for f in dataclasses.fields(ProcessOptions)
    }


def test_the_t90_hold_flag_sets_its_field_only():
    import argparse

    from kerchief.commands._options import add_t90_flag

    p = argparse.ArgumentParser()
    add_processing_options(p)
    add_t90_flag(p)
    options = options_from_args(p.parse_args(["--t90-min-hold-s", "2.5"]))
    assert options.t90_min_hold_s == 2.5
    assert dataclasses.replace(options, t90_min_hold_s=ProcessOptions().t90_min_hold_s) == (
        ProcessOptions()
    )


def test_no_flag_gives_the_defaults():
    assert _options() == ProcessOptions()
    assert _options(simulate=False) == ProcessOptions()


def _values(tmp_path) -> dict[str, tuple[list[str], object]]:
    fit = tmp_path / "fit.json"
    fit.write_text(json.dumps({"params": {"k_tension_n_m": {"value": 55.0}}}))
    return {  # flag -> (its arguments, the value the option must then hold)
        "--segmenter": (["sam2"], "sam2"),
        "--sam2-checkpoint": (["w.pt"], "w.pt"),
        "--sam2-config": (["c.yaml"], "c.yaml"),
        "--sam2-image-size": (["256"], 256),
        "--sam2-device": (["cpu"], "cpu"),
        "--prompt-box": (["1,2,30,40"], "1,2,30,40"),
        "--prompt-point": (["5,6"], ("5,6",)),
        "--prompt-bg-point": (["7,8"], ("7,8",)),
        "--area-form": (["median"], "median"),
        "--no-register-depth": ([], False),
        "--no-sim": ([], False),
        "--seed": (["7"], 7),
        "--wrist-wait-ms": (["40"], 40.0),
        "--sim-params": ([str(fit)], {"source": str(fit), "params": {"k_tension_n_m": 55.0}}),
    }


@pytest.mark.parametrize("flag", [f.flag for f in MEASURING_FLAGS])
def test_each_flag_changes_the_option_it_names_and_no_other(tmp_path, flag):
    spec = next(f for f in MEASURING_FLAGS if f.flag == flag)
    args, expected = _values(tmp_path)[flag]
    # a SAM-2 flag is only taken with --segmenter sam2: compare against that
    base = ["--segmenter", "sam2"] if flag.startswith("--sam2-") else []
    before, after = _options(*base), _options(*base, flag, *args)
    assert getattr(after, spec.option) == expected
    assert _changed(before, after) == {spec.option}


def test_a_sam2_flag_without_sam2_is_refused():
    for flag, value in (("--sam2-device", "cpu"), ("--sam2-image-size", "256")):
        with pytest.raises(ConfigError, match=f"{flag} is only used with --segmenter sam2"):
            _options(flag, value)

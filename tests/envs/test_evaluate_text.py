"""`kerchief eval`'s text speaks the one censored-t90 vocabulary of process and report: a t90
not reached is counted, never averaged ("3.20 ± 0.14 s (2/3 reached)", "not reached (0/2)")."""

from __future__ import annotations

from kerchief.envs.evaluate import describe

REASON = "reached 90% at 9.73 s but the recording ended 0.27 s later (needs 1.00 s)"


def _result(t90s: list[float | None]) -> dict:
    episodes = [
        {"seed": i, "return": 1.0, "unfolding_steady_mean": None, "commands_clipped": 0,
         "t90_s": t, "t90_reason": REASON if t is None else None}
        for i, t in enumerate(t90s)
    ]  # fmt: skip
    return {"policy": "scripted-accel", "episodes": episodes, "success_rate": 0.0,
            "success_threshold": 0.9, "html": "e.html", "json": "e.json",
            "unfolding_steady_mean": {"mean": None, "sd": None, "n": 0}}  # fmt: skip


def test_some_reached_are_averaged_and_the_others_counted():
    text = describe(_result([3.1, 3.3, None]))
    # 3.1 and 3.3: mean 3.20, sd (n-1) 0.14; the third is counted, not averaged in
    assert "t90 3.20 ± 0.14 s (2/3 reached)" in text, text
    assert "(n=" not in text
    lines = text.splitlines()
    assert "t90 3.10 s," in lines[1] and "t90 not reached," in lines[3], text


def test_none_reached_is_not_reached_with_the_count():
    text = describe(_result([None, None]))
    assert "t90 not reached (0/2)" in text and "never" not in text, text

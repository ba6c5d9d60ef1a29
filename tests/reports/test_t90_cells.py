"""A t90 that is not reached (censored) reads "not reached" in the cards and the session
rows, and the group statistics count it instead of averaging it in."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from kerchief.reports.experiment import (
    Session,
    _group_html,
    describe,
    group_table,
    session_table,
)
from kerchief.reports.session_report import headline_cards

CENSORED = "reached 90% at 9.73 s but the recording ended 0.27 s later (needs a 1 s hold)"


def _session(name: str, group: str, t90_s: float | None, reason: str | None) -> Session:
    summary = {"t90_s": t90_s, "t90_reason": reason, "t90_min_hold_s": 1.0, "frames": 3}
    curves = pd.DataFrame({"t_s": [0.0, 1.0], "unfolding": [0.5, 0.6], "sim_unfolding": [0.5, 0.6]})
    return Session(Path(name), group, group, summary, curves, None)


def test_censored_t90_card_names_the_reason():
    html = headline_cards({"t90_s": None, "t90_reason": CENSORED, "t90_min_hold_s": 1.0})
    assert "not reached" in html and "0.27 s later" in html and "9.73 s" not in html.split("at")[0]
    reached = headline_cards({"t90_s": 3.5, "t90_reason": None, "t90_min_hold_s": 1.0})
    assert "3.50 s" in reached and "held ≥ 1 s" in reached


def test_group_t90_is_averaged_over_sessions_that_reached_it_and_counts_the_rest():
    sessions = [
        _session("a", "inject", None, CENSORED),
        _session("b", "inject", None, "never reached 90%"),
        _session("c", "accel", 3.0, None),
        _session("d", "accel", 5.0, None),
        _session("e", "accel", None, CENSORED),
    ]
    table = session_table(sessions, 0.9)
    groups = group_table(table, 0.9).set_index("group")
    assert groups.loc["inject", "t90_s_n"] == 0 and groups.loc["inject", "t90_not_reached"] == 2
    assert groups.loc["accel", "t90_s_mean"] == 4.0 and groups.loc["accel", "t90_not_reached"] == 1
    html = _group_html(table, 0.9)
    assert "not reached (0/2)" in html and "(2/3 reached)" in html
    assert "9.7" not in html  # the censored crossing time is never averaged in
    # 3.0 and 5.0: mean 4.00, sd (n-1) 1.41; the command's text says the same
    assert "4.00 ± 1.41 s (2/3 reached)" in html
    text = describe({"sessions": 5, "groups": groups.reset_index().to_dict(orient="records"),
                     "html": "r.html", "groups_table": {"csv": "g.csv"}})  # fmt: skip
    assert "inject: n=2" in text and "t90 not reached (0/2)" in text, text
    assert "t90 4.00 ± 1.41 s (2/3 reached)" in text, text

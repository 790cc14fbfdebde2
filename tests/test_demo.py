"""The demo's line (scripts/demo.py): the episodes it ran beside the policy's success rate on the whole
set, read from the report its model card (or Table I) shows. The ROS run itself: tests/ros/."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import demo  # noqa: E402


def _card_sr(model: str, test_set: str) -> str:
    """The SR a model card's results table shows for a set ("78.0 %")."""
    card = (ROOT / "models" / model / "README.md").read_text()
    row = re.search(rf"^\| {re.escape(test_set)} \| ([0-9.]+ %) ", card, re.M)
    assert row, f"models/{model}/README.md has no {test_set} row"
    return row.group(1)


def test_the_line_puts_the_episodes_beside_the_model_cards_whole_set_rate():
    rate = demo.whole_set("models/mf-dagger-long", "", "test-2")
    assert rate is not None and rate["report"] == "models/mf-dagger-long/eval-test-2.json"
    card = json.loads((ROOT / rate["report"]).read_text())
    first = card["episodes"][:6]  # the demo's episodes, as the card's own run ended them
    line = demo.summary_line(first, "models/mf-dagger-long", "test-2", rate)
    k = sum(e["outcome"] == "success" for e in first)
    assert line == (
        f"{k} of 6 reached the goal; models/mf-dagger-long solves {_card_sr('mf-dagger-long', 'test-2')} "
        f"of test-2 ({card['summary']['episodes']} episodes)"
    )


@pytest.mark.parametrize(
    ("resolved", "shield", "report"),
    [
        ("mpc", "", "results/mpc-test-2.json"),
        ("models/mf-dagger-long", "mpc", "results/mf-dagger-long+shield-mpc-test-2.json"),
        ("models/mf-ppo", "", "models/mf-ppo/eval-test-2.json"),
        ("apf", "", "results/apf-test-2.json"),
    ],
)
def test_every_method_and_shield_reads_its_own_report(resolved: str, shield: str, report: str) -> None:
    rate = demo.whole_set(resolved, shield, "test-2")
    assert rate is not None and rate["report"] == report
    rep = json.loads((ROOT / report).read_text())
    assert rate["success_rate"] == rep["summary"]["success_rate"] and rate["episodes"] == 500


def test_a_policy_without_a_whole_set_report_says_so():
    assert demo.whole_set("models/mf-td3", "mpc", "test-2") is None  # no such evaluation here
    line = demo.summary_line([{"outcome": "success"}, {"outcome": "collision"}], "x", "val-1", None)
    assert line.startswith("1 of 2 reached the goal; no whole-set evaluation of x on val-1 is here")

"""The demo's picture of a bag (scripts/run_episodes.plot_bag): one panel per recorded episode.

Two lock-step apf episodes of test-2 over ROS, both collisions (one with a dynamic, one with a
static obstacle), so the simulator's end events say what the USV hit and each panel marks it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import ros_helpers as rh

START, N = 10, 2  # test-2 episodes 10 and 11: apf hits a dynamic, then a static obstacle (short episodes)


def test_plot_bag_draws_one_panel_per_episode_with_its_collision(
    ros_install: Path, domain_id: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sys.path.insert(0, str(rh.REPO / "scripts"))
    import matplotlib.pyplot as plt
    import run_episodes

    from marineformer.contract.bags import bag_episodes, read_bag
    from marineformer.evaluation.episodes import evaluate
    from marineformer.evaluation.plots import collision_label

    bag = tmp_path / "bag"
    report = run_episodes.run(
        "test-2", START, N, "apf", bag, tmp_path / "logs", install=ros_install, timeout=180.0
    )
    assert report["errors"] == []
    core = evaluate("apf", "test-2", episodes=N, start=START)["episodes"]
    episodes, _ = bag_episodes(read_bag(bag))
    # the end event names what the core env says the USV hit
    assert [(ep.end["outcome"], ep.end["hit"]) for ep in episodes] == [(e["outcome"], e["hit"]) for e in core]
    assert {e["hit"] for e in core} == {"static", "dynamic"}

    built = []  # the figure plot_bag draws and saves (drawn once: its streamlines are most of the test)
    real = run_episodes.bag_figure
    monkeypatch.setattr(run_episodes, "bag_figure", lambda *a, **k: built.append(real(*a, **k)) or built[-1])
    png = run_episodes.plot_bag(bag, tmp_path / "bag.png", policy="apf")
    assert png.read_bytes()[:4] == b"\x89PNG"
    (fig,) = built
    try:
        panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
        bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
        assert len(panels) == N and len(bars) == 1 and bars[0].get_ylabel() == "current speed (m/s)"
        for ax, ep, ref in zip(panels, episodes, core, strict=True):
            assert ax.get_title().startswith(f"test-2 episode {ref['index']}: collision")
            assert len(ax.collections) > 0  # the current's streamlines: the scene was rebuilt
            (mark,) = [ln for ln in ax.get_lines() if ln.get_marker() == "X"]
            assert mark.get_label() == collision_label(ref["hit"])
            odom = ep.steps[max(ep.steps)]["odom"].pose.pose.position
            assert tuple(mark.get_xydata()[0]) == (odom.x, odom.y)  # at the USV's last position
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "dynamic obstacle track" in labels and "static obstacle" in labels
        assert fig.get_suptitle() == "bag: apf"  # the figure's title names the bag and the policy
    finally:
        plt.close(fig)

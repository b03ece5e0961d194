"""The trajectory figures of docs/scenarios.md (mnbv_opt.viz.scenario): four labelled panels drawn from
the scenario's own paths, a legend by group or by target, the groups' first crossing, the command."""

import numpy as np
import pytest

from mnbv_opt.sim.scenarios import bundled_scenario
from mnbv_opt.viz.scenario import LEGEND_TARGETS, fig_trajectories, first_crossing, main


def _legend_labels(fig):
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


@pytest.mark.parametrize("name", ["crossing", "swarm"])
def test_figure_draws_every_path_in_four_labelled_panels(name, tmp_path):
    scn = bundled_scenario(name)
    fig = fig_trajectories(scn, tmp_path / f"{name}.png", frames=60)
    assert (tmp_path / f"{name}.png").stat().st_size > 20_000 and (tmp_path / f"{name}.pdf").is_file()
    ax3, front, top, xt = fig.axes[:4]
    assert "(m)" in ax3.get_zlabel() and xt.get_xlabel() == "time (s)"
    for ax in (front, top, xt):
        assert "(m)" in ax.get_ylabel() and ("(m)" in ax.get_xlabel() or "(s)" in ax.get_xlabel())
    # the x-against-time panel holds one line per target: the scenario's own x(t)
    X = scn.truth(60)
    lines = xt.get_lines()
    assert len(lines) == scn.n
    for i, ln in enumerate(lines):
        np.testing.assert_allclose(ln.get_ydata(), X[:, i, 0])
    labels = _legend_labels(fig)
    assert "start (t = 0)" in labels and any(lab.startswith("end (t = ") for lab in labels)


def test_legend_by_group_or_by_target():
    cross = _legend_labels(fig_trajectories(bundled_scenario("crossing"), frames=40))
    assert "group A (3 targets)" in cross and "group B (3 targets)" in cross
    swarm = _legend_labels(fig_trajectories(bundled_scenario("swarm"), frames=10))
    assert bundled_scenario("swarm").n > LEGEND_TARGETS and "20 targets, one colour each" in swarm
    rings = _legend_labels(fig_trajectories(bundled_scenario("olympic_rings"), frames=10))
    assert [lab for lab in rings if lab.startswith("target ")] == [f"target {i}" for i in range(5)]


def test_first_crossing_is_the_first_swap_of_the_groups_order():
    scn = bundled_scenario("crossing")
    k = first_crossing(scn)
    X = scn.truth()
    a = [i for i, p in enumerate(scn.targets) if p.group == "A"]
    b = [i for i, p in enumerate(scn.targets) if p.group == "B"]
    d = X[:, a, 0].mean(axis=1) - X[:, b, 0].mean(axis=1)
    assert k > 0 and np.sign(d[k]) != np.sign(d[0]) and np.all(np.sign(d[:k]) == np.sign(d[0]))
    assert first_crossing(bundled_scenario("olympic_rings")) is None
    labels = _legend_labels(fig_trajectories(scn, frames=60))
    assert f"at t = {scn.times()[k]:.2f} s (groups cross)" in labels


def test_command_writes_one_figure_per_scenario_and_refuses_a_bad_name(tmp_path, capsys):
    assert main(["crossing", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "crossing.png").is_file()
    assert main(["no_such_scenario", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_scenario: no such scenario file" in err

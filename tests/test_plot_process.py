"""The plotting process `gcs sim` forks early (gcs.sim.plot_process): it draws the plots it is
sent, and a child that draws nothing reports it, so that the parent plots itself."""

from __future__ import annotations

import numpy as np

from gcs.sim.plot_process import PlotProcess
from gcs.sim.results import plot_files

PNG = b"\x89PNG\r\n\x1a\n"


def _args(team, out, turn_t=3.0):
    t = np.linspace(0.0, 8.0, 81)
    rng = np.random.default_rng(0)
    xd = np.zeros((81, 5, 10))
    xd[:, :, 0] = t[:, None]
    x = xd + 0.01 * rng.normal(size=xd.shape)
    return (t, x, xd, team, "test", "closed", turn_t, out)


def test_the_child_draws_every_plot_it_is_sent(tmp_path, team):
    p = PlotProcess.start()
    assert p is not None
    assert p.send(_args(team, tmp_path))
    assert p.wait()
    for f in plot_files(tmp_path).values():
        assert f.read_bytes()[:8] == PNG, f


def test_a_child_sent_nothing_or_failing_reports_failure(tmp_path, team):
    p = PlotProcess.start()
    assert p is not None
    p.close()  # nothing to draw (the run failed before its plots)
    assert not p.wait() and not p.send(_args(team, tmp_path))
    p = PlotProcess.start()
    assert p is not None
    assert p.send(_args(team, tmp_path / "no" / "such" / "folder"))  # savefig fails in the child
    assert not p.wait()

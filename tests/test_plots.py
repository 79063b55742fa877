"""The figures draw what the metrics evaluate."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from endoservo.experiments.trajectories import SineTrajectory
from endoservo.plots import fig8


def test_fig8_leaves_out_the_lead_in_the_metrics_leave_out(monkeypatch, tmp_path):
    """A 4 s master evaluated after 0.8 s: the loop drew nothing past a sine period (5 s),
    and its ideal line spanned the sine's range instead of the data's."""
    drawn = {}

    def keep(fig, path):
        drawn["lines"] = [ln.get_xydata() for ln in fig.axes[0].get_lines()]
        return path

    monkeypatch.setattr(fig8, "save_figure", keep)
    t = 0.001 * np.arange(1, 4001)
    d = np.column_stack([10 * np.sin(t), 20 * np.cos(t)])
    res = SimpleNamespace(t_s=t, theta_d_deg=d, theta_deg=0.9 * d)
    fig8.plot_fig8({(90.0, "none"): res}, [90.0], SineTrajectory(), tmp_path / "f.png", ["none"],
                   discard_s=0.8)  # fmt: skip
    loop, ideal = drawn["lines"]
    assert len(loop) == int((t > 0.8).sum())
    np.testing.assert_allclose(loop[:, 0], d[t > 0.8, 0])
    np.testing.assert_allclose(ideal[:, 0], [d[t > 0.8, 0].min(), d[t > 0.8, 0].max()])
    fig8.plot_fig8({(90.0, "none"): res}, [90.0], SineTrajectory(), tmp_path / "f.png", ["none"])
    assert drawn["lines"][0].shape[0] == 0  # by default the sine's first 5 s are left out

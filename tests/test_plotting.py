"""The learning curves' figure (ppo_jax.io.plotting): one line per configuration with its 95% band,
the band inside the range of the seeds' values (a probability's in [0, 1])."""

from __future__ import annotations

import numpy as np

from ppo_jax.io import plotting


def test_curves_bands_stay_inside_the_seeds_range(tmp_path, monkeypatch):
    import matplotlib.axes

    bands = []
    draw = matplotlib.axes.Axes.fill_between

    def recording(self, x, low, high, **kwargs):
        bands.append((np.asarray(low), np.asarray(high)))
        return draw(self, x, low, high, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "fill_between", recording)
    # p(optimal arm) of 20 seeds over 30 iterations: 19 reach 1, one stays near 0.4.
    rise = np.linspace(0.01, 1.0, 30)
    p = np.vstack([np.tile(rise, (19, 1)), np.full((1, 30), 0.4)])
    path = plotting.plot_curves([("kl-forward", {"p_optimal": p}, 32)], tmp_path / "curves.png", ("p_optimal",))
    assert path.exists() and path.with_suffix(".svg").exists()
    ((low, high),) = bands
    assert np.all(low >= p.min(axis=0)) and np.all(high <= p.max(axis=0)) and np.all(high <= 1.0)
    assert np.all(low <= p.mean(axis=0)) and np.all(p.mean(axis=0) <= high)
    assert np.all(high[-5:] > low[-5:])  # a band, not a line

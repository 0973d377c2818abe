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


def test_the_return_is_drawn_from_the_first_iteration_every_seed_has_ended_an_episode(tmp_path, monkeypatch):
    # Before a seed's first episode ends the trainer reports its initial return, 0: not a return,
    # so the curve starts where every seed has one; other metrics are drawn from the start.
    import matplotlib.axes

    lines = []
    draw = matplotlib.axes.Axes.plot

    def recording(self, x, y, *args, **kwargs):
        lines.append(np.asarray(y, dtype=np.float64))
        return draw(self, x, y, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", recording)
    episodes = np.array([[0, 0, 3, 0, 1], [0, 2, 0, 1, 0]])
    returns = np.array([[0.0, 0.0, -300.0, -300.0, -50.0], [0.0, -280.0, -280.0, -100.0, -100.0]])
    data = {"episode_return": returns, "episodes": episodes, "reward": returns / 1000}
    drawn = plotting.drawn("episode_return", data)
    np.testing.assert_array_equal(np.isnan(drawn), np.tile([True, True, False, False, False], (2, 1)))
    np.testing.assert_array_equal(drawn[:, 2:], returns[:, 2:])
    np.testing.assert_array_equal(plotting.drawn("reward", data), returns / 1000)
    np.testing.assert_array_equal(plotting.drawn("episode_return", {"episode_return": returns}), returns)
    plotting.plot_curves([("clip", data, 2048)], tmp_path / "curves.png", ("episode_return", "reward"))
    mean_return, mean_reward = lines
    np.testing.assert_array_equal(np.isnan(mean_return), [True, True, False, False, False])
    np.testing.assert_allclose(mean_return[2:], [-290.0, -200.0, -75.0])
    assert not np.isnan(mean_reward).any()


def test_a_figure_drawn_again_from_the_same_data_is_the_same_svg(tmp_path):
    # Committed figures are redrawn by --replot: the same data must leave the same bytes (no date,
    # no random element ids), and other data other bytes.
    rng = np.random.default_rng(0)
    returns = rng.normal(size=(5, 20)).cumsum(axis=1)
    svgs = []
    for name, data in (("a", returns), ("b", returns), ("c", returns + 1.0)):
        path = plotting.plot_curves([("clip", {"episode_return": data}, 32)], tmp_path / f"{name}.png")
        svgs.append(path.with_suffix(".svg").read_bytes())
    assert svgs[0] == svgs[1] and svgs[0] != svgs[2]
    assert b"<dc:date>" not in svgs[0]

"""rtrrl/plots.py: the boxes and bands that the report and the studies draw."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rtrrl.plots import band_plot, grouped_boxplot  # noqa: E402


def test_grouped_boxes_sit_side_by_side_per_cell_and_empty_groups_are_left_out():
    fig, ax = plt.subplots()
    boxes = grouped_boxplot(ax, ["a", "b"], [("pre", {"a": [1, 2, 3], "b": [4, 5]}), ("fine", {"a": [2, 9], "b": []})])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["a\npre", "a\nfine", "b\npre"]
    assert list(ax.get_xticks()) == [0, 1, 3]  # one empty slot between the cells
    assert [line.get_ydata()[0] for line in boxes["medians"]] == [2.0, 5.5, 4.5]
    assert grouped_boxplot(ax, ["a"], [("pre", {"b": [1.0]})]) is None
    plt.close(fig)


def test_a_band_is_the_median_over_runs_cut_to_the_shortest_with_a_std_band():
    fig, ax = plt.subplots()
    band_plot(ax, [np.array([0.0, 1.0, 2.0]), np.array([2.0, 3.0, 4.0, 5.0]), np.array([1.0, 5.0, 0.0])], "x")
    x, y = ax.lines[0].get_data()
    assert list(x) == [0, 1, 2] and list(y) == [1.0, 3.0, 2.0]
    (band,) = ax.collections
    top = band.get_paths()[0].vertices[:, 1].max()
    assert np.isclose(top, max(np.median(c) + np.std(c) for c in ([0, 2, 1], [1, 3, 5], [2, 4, 0])))
    plt.close(fig)

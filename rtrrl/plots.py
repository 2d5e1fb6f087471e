"""Plots shared by the report (reports/make_report.py) and the studies (experiments/studies/finetune_study.py): a median
± std band over runs, and boxplots of groups of evaluation returns side by side per cell."""

from __future__ import annotations

import numpy as np


def band_plot(ax, curves: list[np.ndarray], label: str, **line):
    """Median over the curves (runs, truncated to the shortest) with a ±std band."""
    n = min(len(c) for c in curves)
    data = np.stack([c[:n] for c in curves])
    x = np.arange(n)
    median, std = np.median(data, axis=0), data.std(axis=0)
    ax.plot(x, median, label=label, **line)
    ax.fill_between(x, median - std, median + std, alpha=0.25)


def grouped_boxplot(ax, cells: list[str], groups: list[tuple[str, dict[str, list[float]]]]):
    """Per cell one box per group (name, {cell: values}), the groups side by side; empty groups are left out.
    Returns matplotlib's dict of the boxes' artists (None if there is nothing to draw)."""
    positions, data, labels = [], [], []
    for i, cell in enumerate(cells):
        for j, (name, values) in enumerate(groups):
            if values.get(cell):
                positions.append((len(groups) + 1) * i + j)
                data.append(values[cell])
                labels.append(f"{cell}\n{name}")
    if not data:
        return None
    boxes = ax.boxplot(data, positions=positions, widths=0.7)
    ax.set_xticks(positions, labels)
    return boxes

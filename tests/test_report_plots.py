"""The end-of-run plots: both figures titled and labelled, the truth lines drawn when the truth is known."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest

from companion.service.report import Recorder, Truth, save_plots

matplotlib.use("Agg")


def _run() -> tuple[Recorder, Truth]:
    rec = Recorder()
    t = np.arange(0.0, 600.0, 2.0)
    for k, tk in enumerate(t):
        rec.sample(float(tk), (0.0, 0.0), {2: (1000.0, 0.0), 3: (-1000.0 - 10 * k, 0.0)}, k < 200, 0.9, 2.0)
    far = np.where(
        t < 400, -1000.0, -4000.0
    )  # at 400 s tracker 3 leaves the relay's 3 km (an ideal relay still connects)
    pos = {1: np.zeros((t.size, 2)), 2: np.c_[np.full(t.size, 1000.0), np.zeros(t.size)],
           3: np.c_[far, np.zeros(t.size)]}  # fmt: skip
    return rec, Truth(t, pos, {1: "relay", 2: "tracker", 3: "tracker"})


def _figures(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    import matplotlib.pyplot as plt

    figs: list[Any] = []
    real = plt.Figure.savefig

    def keep(self: Any, *a: Any, **k: Any) -> None:
        figs.append(self)
        real(self, *a, **k)

    monkeypatch.setattr(plt.Figure, "savefig", keep)
    return figs


def test_plots_have_titles_labels_and_the_truth_lines(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    figs = _figures(monkeypatch)
    rec, truth = _run()
    paths = save_plots(rec, truth, tmp_path / "r", title="ci: hybrid", range_m=3000.0, mode="single")
    assert [Path(p).name for p in paths] == ["r_trajectory.png", "r_connectivity.png"]
    traj, conn = (f.axes[0] for f in figs)
    for ax in (traj, conn):
        assert ax.get_title().startswith("ci: hybrid") and ax.get_xlabel() and ax.get_ylabel()
    labels = [ln.get_label() for ln in conn.get_lines()]
    assert "ideal relay could connect (truth)" in labels and "connected (truth)" in labels
    ratio = next(ln for ln in conn.get_lines() if ln.get_label().startswith("ratio"))
    y = np.asarray(ratio.get_ydata(), dtype=float)
    assert y[10] == pytest.approx(1.0) and y[-1] == pytest.approx(400 / 598, abs=0.01)  # 400 s of 598 ideal
    legend = conn.get_legend()
    assert (
        legend is not None and legend.get_bbox_to_anchor().y0 < conn.get_window_extent().y0
    )  # below the axes


def test_without_the_truth_no_truth_lines(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    figs = _figures(monkeypatch)
    rec, _ = _run()
    save_plots(rec, None, tmp_path / "r", title="live", range_m=3000.0)
    labels = [ln.get_label() for ln in figs[1].axes[0].get_lines()]
    assert not any("truth" in lb for lb in labels) and "connection probability (planner)" in labels

"""The state set's baselines next to the report's success figure and table."""

from __future__ import annotations

from lfd_study.analysis import figures
from lfd_study.analysis.compute import compute_analysis
from lfd_study.analysis.inputs import AnalysisInput
from lfd_study.analysis.report import _baselines_html
from lfd_study.learning.baselines import held_out_baselines


def test_baselines_are_drawn_and_written_next_to_success() -> None:
    summary = held_out_baselines().summary()
    text = _baselines_html(summary)
    assert summary["state_set_version"] in text
    assert f"{summary['best_constant']:.2f}" in text
    assert "not computed" in _baselines_html(None)

    result = compute_analysis(AnalysisInput(study="1 test", participants=()))
    plain = figures.success_figure(result)
    assert not plain.axes[0].lines
    drawn = figures.success_figure(result, summary)
    heights = sorted(line.get_ydata()[0] for line in drawn.axes[0].lines)
    assert heights == sorted([summary["supervisor"], summary["best_constant"], summary["random"]])

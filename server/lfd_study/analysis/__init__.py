"""The paper's analysis of a stored study: statistics, figures, the HTML/CSV report.

Loading is kept apart from computing so every number can be tested on generated data:

- `loader.load_analysis_input(session, study_id)` reads the store into an `AnalysisInput`
  (plain frozen dataclasses, `inputs.py`), excluding withdrawn participants;
- `compute.compute_analysis(data)` gives an `AnalysisResult` — every number of the report;
  `result.to_dict()` is its JSON form, what the dashboard's Analysis tab renders;
- `report.write_report(data, out_dir)` writes index.html, the figures (PNG + SVG) and the
  CSV tables (`lfd-study report --study ID --out DIR`).

Nothing is imported here, so that importing a sibling (e.g. the CSV export) does not pull in
matplotlib.
"""

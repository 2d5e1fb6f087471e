"""The report (`python reports/make_report.py`): every figure and table of the paper from the pipeline's outputs."""

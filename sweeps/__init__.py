"""Optuna sweeps over the fine-tuning recipe: `python sweeps/grid.py`, `python sweeps/bayes.py --trials 100`."""

"""`hil report`: a run log or a suite summary as figures (PNG, matplotlib) and tables (rich).

- `series`: time series out of a run log, on the run's time axis (s from the run start).
- `summary`: the suite summary (summary.json written by `hil suite`), read and checked.
- `suite`: which suite figures apply, from the cases' params (groups, swept keys, controllers).
- `tables`: the rich tables (a run's verdicts and metrics; every case of a suite).
- `figures`: the matplotlib figures, in the papers' style; matplotlib is imported only there,
  and only when a figure is drawn (the `plot` extra).
"""

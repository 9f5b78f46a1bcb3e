"""Fleet condition monitoring (pure Python; dask, duckdb and matplotlib are imported lazily).

- layout: ROOT/<bus_id>/<start time>.<csv|bag> -> entries, and what was skipped and why
- store: the DuckDB file of per-recording, per-door rows and of failures
- tasks: one recording -> rows (the work of one Dask task)
- trend: per door f0 / zeta series and the change detector
- simfleet: a simulated fleet with wear, its truth beside it
- report: the HTML trend report
"""

"""Service functions: the only place that combines the database, the readers and the estimator.

The API routers and the CLI call these; they hold no SQL of their own.
"""

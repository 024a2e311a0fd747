"""The historian assessment's I/O: reading long-form files, running on Dask, writing reports.

::

    plan = plan_tasks("plant.parquet", loops_per_task=200)   # tasks of many loops
    results = run_assessment(plan, workers=2)                # serial, LocalCluster or scheduler
    write_json(results, "a.json"); write_csv(results, "a.csv"); write_html(results, "a.html")
"""

from loopdoctor.historian.report import write_csv, write_html, write_json
from loopdoctor.historian.run import run_assessment
from loopdoctor.historian.sources import (
    AssessTask,
    HistorianInputError,
    Plan,
    plan_sessions,
    plan_tasks,
)

__all__ = [
    "AssessTask",
    "HistorianInputError",
    "Plan",
    "plan_sessions",
    "plan_tasks",
    "run_assessment",
    "write_csv",
    "write_html",
    "write_json",
]

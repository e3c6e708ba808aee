"""The results report: the newest one `hcsp report` wrote, for the dashboard's headline table."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from api.deps import EngineDep
from api.schemas import ReportOut
from league.studies.report import latest_report

router = APIRouter(tags=["reports"])


@router.get("/reports/latest", response_model=ReportOut, responses={404: {"description": "no report written yet"}})
def show_latest_report(engine: EngineDep) -> ReportOut:
    """The newest report's runs, file and headline table (what, ours, the paper's figure)."""
    report = latest_report(engine)
    if report is None:
        raise HTTPException(status_code=404, detail="no report yet: `hcsp report RUN... --out docs/results.md` "
                                                    "writes one")
    return ReportOut(id=report.id, runs=report.runs, path=report.path, headline=report.headline,
                     created_at=report.created_at)

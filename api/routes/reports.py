"""The results report: the newest one `hcsp report` wrote, for the dashboard's headline table."""

from __future__ import annotations

import sqlalchemy as sa
from fastapi import APIRouter, HTTPException

from api.deps import EngineDep
from api.pagination import Cursor, Limit, fetch_page
from api.schemas import Page, ReportOut
from league.store.db import read_session
from league.store.models import Report
from league.studies.report import latest_report

router = APIRouter(tags=["reports"])


def _out(report: Report) -> ReportOut:
    return ReportOut(id=report.id, runs=report.runs, path=report.path, headline=report.headline,
                     created_at=report.created_at)


@router.get("/reports", response_model=Page[ReportOut])
def list_reports(engine: EngineDep, limit: Limit = 50, cursor: Cursor = None) -> Page[ReportOut]:
    """The reports `hcsp report --record` kept, newest first (an empty list before the first)."""
    with read_session(engine) as session:
        return fetch_page(session, sa.select(Report), Report.id, limit, cursor, lambda rows: [_out(r) for r in rows])


@router.get("/reports/latest", response_model=ReportOut, responses={404: {"description": "no report written yet"}})
def show_latest_report(engine: EngineDep) -> ReportOut:
    """The newest report's runs, file and headline table (what, ours, the paper's figure)."""
    report = latest_report(engine)
    if report is None:
        raise HTTPException(status_code=404, detail="no report yet: `hcsp report RUN... --out docs/results.md` "
                                                    "writes one")
    return _out(report)

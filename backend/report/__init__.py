"""PDF knee kinematics reports (Jinja2 HTML/CSS → WeasyPrint; matplotlib SVG figures).  docs/report.md."""

from backend.report.render import Photo, ReportError, ReportInput, ReportUnavailable, render_html, render_report

__all__ = ["Photo", "ReportError", "ReportInput", "ReportUnavailable", "render_html", "render_report"]
